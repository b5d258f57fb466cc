"""Fixtures for the synth tests (see conftest.py).

``synthetic_smoke_root``: the synthetic benchmark at the smoke size (seed 0), generated once per
test session into a temporary folder; its ``benchmark_datasets`` path. Other areas' tests (training,
runs, tables) use it as their data root.
"""

import pytest


@pytest.fixture(scope="session")
def synthetic_smoke_root(tmp_path_factory):
    from prbench.data import synthetic

    out = tmp_path_factory.mktemp("synthetic-smoke")
    return synthetic.generate(out, size="smoke", seed=0, progress=False)
