"""Shared test configuration. Fixtures live in one module per area, loaded here:
fixtures_data (hand-built benchmark trees), fixtures_synth (the synthetic smoke tree),
fixtures_train (trained smoke models), fixtures_models (the model tests' thread setting)."""

import os

os.environ.setdefault("PRBENCH_NO_PROGRESS", "1")

pytest_plugins = ["fixtures_data", "fixtures_synth", "fixtures_train", "fixtures_models"]


def pytest_collection_modifyitems(config, items):
    # the longest tests (marked slow, with their measured seconds) run first, longest first: under
    # pytest-xdist (`pytest -n 2`, CI) they then start at once, one on each worker, instead of
    # last, where the suite would wait on them alone (results/performance.md, "CI")
    def weight(item):
        slow = item.get_closest_marker("slow")
        return 0.0 if slow is None else -float(slow.kwargs.get("seconds", 1))

    items.sort(key=weight)
