"""What the portable numeric mode costs (skipped by default; ``pytest tests/benchmarks
--benchmark-only -k numerics``): one training step of a method at the regress and cpu profiles in
the native and in the portable mode, side by side.

A mode is chosen once per process (MKL and ATen pick their kernels at their first call), so each
measurement is a child process that builds the network, warms up and times steps on random
clouds; its median step time is the benchmark's ``extra_info["median_step_s"]``, the figure
without Python's start-up.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

STEP = r"""
import prbench, json, sys, time, torch
from prbench.catalog import load_card
from prbench.train import card_loss, initial_model, split_descriptors
from prbench.numerics import fingerprint
torch.set_num_threads(1)
method, profile, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
card = load_card("methods", method, profile=profile)
tr = card["train"]
q, p, n = tr["queries_per_batch"], tr["positives"], tr["negatives"]
model = initial_model(card, 0).train()
opt = torch.optim.Adam(model.parameters(), lr=1e-4)
loss = card_loss(card)
g = torch.Generator().manual_seed(0)
clouds = torch.rand(q * (1 + p + n + 1), card["model"]["num_points"], 3, generator=g) - 0.5
times = []
for i in range(steps + 2):
    t = time.perf_counter()
    opt.zero_grad()
    loss(*split_descriptors(model(clouds), q, p, n)).backward()
    opt.step()
    if i >= 2:
        times.append(time.perf_counter() - t)
print(json.dumps({"times": times, "mode": fingerprint()["mode"]}))
"""


def _step_times(method: str, profile: str, mode: str, steps: int = 10) -> list[float]:
    env = {**os.environ, "PRBENCH_NUMERICS": mode}
    out = subprocess.run([sys.executable, "-c", STEP, method, profile, str(steps)], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["mode"] == mode
    return result["times"]


@pytest.mark.parametrize("mode", ["native", "portable"])
@pytest.mark.parametrize("method,profile", [("pn_vlad", "regress"), ("pn_vlad", "cpu"), ("soe", "cpu")])
def test_bench_training_step_by_numeric_mode(benchmark, method, profile, mode):
    """The timed round is a whole child (start-up included); ``extra_info`` holds the child's own
    median step time, the figure results/performance.md compares."""
    times = benchmark.pedantic(_step_times, args=(method, profile, mode), rounds=1, iterations=1)
    benchmark.extra_info.update(method=method, profile=profile, mode=mode,
                                median_step_s=sorted(times)[len(times) // 2])
