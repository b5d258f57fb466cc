"""The GPU check (prbench/gpucheck.py) in its dry mode, on the CPU: every section runs to its end
and writes the report; its DDP section is the two-rank gloo run through torchrun (the replicas
agree, each rank takes every other batch) and a one-rank group. A planted difference between
the two sides of the CPU-against-device comparison fails the check."""

from __future__ import annotations

import torch

from prbench.cli import main
from prbench.train.checkpoint import latest_checkpoint


def test_the_dry_gpu_check_runs_every_section_and_writes_its_report(synthetic_smoke_root, tmp_path, capsys,
                                                                     monkeypatch):
    from prbench import gpucheck

    work = tmp_path / "work"
    work.mkdir()
    real = gpucheck.run_check
    monkeypatch.setattr(gpucheck, "run_check", lambda **kw: real(**kw, work=work, trajectory_steps=3))
    out = tmp_path / "gpu-check.md"
    assert main(["gpu-check", "--dry", "--methods", "pn_vlad", "--steps", "1", "--out", str(out),
                 "--data-root", str(synthetic_smoke_root)]) == 0
    text = out.read_text()
    assert text.startswith("# prbench GPU check (dry mode: the CPU, smoke sizes; no GPU figures)")
    assert "Every check passed." in text
    for title in ("## Machine", "## Training step and embedding, smoke profile", "## CPU against the device",
                  "## The same 3 float32 steps twice (the CPU's kernels)", "## Self-attention", "## DDP through torchrun"):
        assert title in text, title
    assert "| pn_vlad " in text and "bit-identical" in text and "equal within float32" in text
    # the DDP runs: one rank in a group of its own, two ranks whose replicas agree
    _, one = latest_checkpoint(work / "ddp-1" / "checkpoints")
    _, two = latest_checkpoint(work / "ddp-2" / "checkpoints")
    assert one["world_size"] == 1 and two["world_size"] == 2 and len(two["rng"]) == 2
    assert len(set(two["replica_digests"])) == 1 and len(two["replica_digests"]) == 2
    # 8 queries, B_q = 2: four batches, every other one per rank
    assert [h["steps"] + h["skipped_batches"] for h in one["history"]] == [4]
    assert [h["steps"] + h["skipped_batches"] for h in two["history"]] == [2]


def test_a_difference_between_the_cpu_and_the_device_fails_the_check(monkeypatch):
    from prbench import gpucheck

    real, calls = gpucheck._steps, []

    def drifting(trainer, device, batches):
        losses = real(trainer, device, batches)
        calls.append(device)
        if len(calls) == 2:                              # the "device" side drifts
            with torch.no_grad():
                next(trainer.model.parameters()).add_(1e-3)
        return losses

    monkeypatch.setattr(gpucheck, "_steps", drifting)
    (sec,) = gpucheck.run_check(dry=True, methods=["pn_vlad"], sections=["cpu-vs-device"], trajectory_steps=2)
    assert sec.rows[0][-1] == "DIFFER" and "pn_vlad: CPU and cpu trajectories differ by 1.00e-03" in sec.failed[0]
    assert not gpucheck.ok([sec])
    assert "**1 check(s) failed.**" in gpucheck.report([sec], dry=True, command="x")


def test_an_unknown_section_is_named(capsys):
    assert main(["gpu-check", "--dry", "--sections", "machine,stepz"]) == 2
    err = capsys.readouterr().err
    assert "no section 'stepz'" in err and "cpu-vs-device" in err
