"""Training benchmarks (skipped by default; run ``pytest tests/benchmarks --benchmark-only``).

Each fast path is timed beside the straightforward implementation it replaces, so the report reads
as a ratio on the same machine:

* a batch's clouds from the in-memory float32 store vs read from the ``.bin`` files per step (the
  official ``load_pc_files``);
* the vectorised loss vs a per-tuple Python loop;
* one training step per method at the smoke and cpu profiles (absolute: seconds per step and,
  from it, clouds per second).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fixtures_train import hand_set, write_place_clouds

from prbench.data.files import read_bin
from prbench.data.tuples import CloudStore, rotate_z, random_angles
from prbench.losses import build_loss

CLOUDS_PER_STEP = 2 * (1 + 2 + 18 + 1)  # PointNetVLAD's 44


# tiny models: torch's intra-op threads only add overhead (and the CI cores are shared);
# one_thread is the shared fixture of tests/fixtures_models.py
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench") / "benchmark_datasets"
    coords = np.stack([np.arange(200) * 5.0, np.zeros(200)], axis=1)
    ts = hand_set(coords)
    write_place_clouds(root, ts.files, coords)
    return root, ts


def test_bench_batch_from_memory(benchmark, tree):
    root, ts = tree
    store = CloudStore(root, ts.files, 4096, preload=True, workers=0, progress=False)
    rng = np.random.default_rng(0)

    def batch():
        idx = rng.integers(len(ts), size=CLOUDS_PER_STEP)
        return torch.from_numpy(rotate_z(store.get_array(idx), random_angles(rng, len(idx))))

    assert benchmark(batch).shape == (CLOUDS_PER_STEP, 4096, 3)


def test_bench_batch_from_disk(benchmark, tree):
    """The straightforward loader: every step reads its 44 .bin files (float64) and rotates in numpy."""
    root, ts = tree
    rng = np.random.default_rng(0)

    def batch():
        out = []
        for k in rng.integers(len(ts), size=CLOUDS_PER_STEP):
            a = rng.uniform() * np.pi - np.pi / 2
            c, s = np.cos(a), np.sin(a)
            out.append(read_bin(root / ts.files[k]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]))
        return torch.from_numpy(np.stack(out).astype(np.float32))

    assert benchmark(batch).shape == (CLOUDS_PER_STEP, 4096, 3)


def _tuples(b=64):
    g = torch.Generator().manual_seed(0)
    f = lambda *s: torch.nn.functional.normalize(torch.randn(*s, 256, generator=g), dim=-1)  # noqa: E731
    return f(b), f(b, 2), f(b, 18), f(b)


def test_bench_loss_vectorised(benchmark):
    loss = build_loss("lazy_quadruplet")
    t = _tuples()
    benchmark(lambda: loss(*t))


def test_bench_loss_loop(benchmark):
    """The straightforward loss: one tuple and one negative at a time."""
    q, pos, neg, other = _tuples()

    def loop():
        total = 0.0
        for b in range(len(q)):
            dp = max(float(((q[b] - p) ** 2).sum()) for p in pos[b])
            first = max(max(0.5 + dp - float(((q[b] - n) ** 2).sum()), 0.0) for n in neg[b])
            second = max(max(0.2 + dp - float(((other[b] - n) ** 2).sum()), 0.0) for n in neg[b])
            total += first + second
        return total / len(q)

    assert loop() == pytest.approx(float(build_loss("lazy_quadruplet")(q, pos, neg, other)), rel=1e-5)
    benchmark(loop)


def _methods():
    try:
        from prbench.catalog import METHODS

        return METHODS.names()
    except Exception:  # noqa: BLE001 - no method cards yet: nothing to parametrise
        return []


@pytest.mark.parametrize("profile", ["smoke", "cpu"])
@pytest.mark.parametrize("method", _methods())
def test_bench_train_step(benchmark, method, profile):
    """One optimiser step of ``method`` on random clouds of the profile's composition."""
    from prbench.catalog import load_card
    from prbench.models import build_model
    from prbench.train import Recipe, train_step

    card = load_card("methods", method, profile=profile)
    r = Recipe.from_card(card)
    torch.manual_seed(0)
    model = build_model(card).train()
    opt = torch.optim.Adam(model.parameters(), lr=r.lr)
    loss = build_loss(card["loss"]["name"])
    clouds = torch.rand(r.queries_per_batch * r.clouds_per_tuple, r.num_points, 3) * 2 - 1

    def step():
        train_step(model, loss, clouds, r.queries_per_batch, r.positives, r.negatives, accumulate=r.accumulate)
        opt.step()
        opt.zero_grad(set_to_none=True)

    benchmark.extra_info["clouds_per_step"] = len(clouds)
    benchmark.pedantic(step, rounds=3, warmup_rounds=1)
