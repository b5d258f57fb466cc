"""The GPU check (``prbench gpu-check``): what prbench's GPU path costs and whether it computes what
the CPU does, in one Markdown report, ready for the first GPU at hand (from a checkout, nothing
installed: ``PYTHONPATH=. python -m prbench.cli gpu-check``; estimated at 5-10 minutes on one GPU,
not yet timed on one).

Sections, each timed, each a table of the report:

* **machine**: torch and its CUDA build, the GPU, the CUDA mode (deterministic kernels, TF32) and
  the execution record a run would get (:func:`prbench.provenance.execution`);
* **steps**: per method at the paper profile, one training step on random clouds of the card's
  batch (B_q tuples of 1 + P + N + 1 clouds): the median step time after a warm-up, in the
  deterministic CUDA mode and without it (its cost), the peak memory, and the embedding rate
  (clouds/s at the card's evaluation batch);
* **cpu-vs-device**: per method at the smoke profile, 20 steps in float64 from the same weights on
  the same batches, on the CPU and on the device: the largest weight difference (float64 CUDA
  kernels sum in other orders than the CPU's, about 1e-12 to 1e-9 after 20 steps; a bug is a
  difference of order 1). PCAN's dropout draws from the device's own generator, so its dropout
  is off here (``model.dropout_off``);
* **repeat**: the same 20 float32 steps twice on the device in the run's CUDA mode: the weight
  digests must be equal bit for bit (with ``PRBENCH_CUDA_DETERMINISTIC=0`` they may not be);
* **attention**: torch's ``scaled_dot_product_attention`` (the CUDA path) against the chunked one
  at the self-attention unit's paper shape, forward and backward;
* **ddp**: ``torchrun`` of ``prbench train`` at the smoke profile, one rank (NCCL on a GPU) and two
  ranks sharing the device (gloo, ``PRBENCH_DIST_BACKEND``): both finish and the replicas' weight
  digests agree.

The **dry mode** (``--dry``, and what runs on a machine without CUDA) runs every section on the
CPU at the smoke profile: the code paths of the check, not GPU figures (cpu-vs-device then
compares the CPU with itself; the report says so in its heading). CI runs it
(``tests/test_gpucheck.py``).
"""

from __future__ import annotations

import copy
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence


SECTIONS = ("machine", "steps", "cpu-vs-device", "repeat", "attention", "ddp")
#: float64 trajectories of CPU and CUDA further apart than this after 20 steps are a bug
TRAJECTORY_TOLERANCE = 1e-6


@dataclass
class Section:
    name: str
    title: str
    headers: list[str]
    rows: list[list] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    seconds: float = 0.0


def random_clouds(n: int, points: int, seed: int, dtype=None):
    """``(n, points, 3)`` clouds like the benchmark's (centred, mean radius about 0.5)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, points, 3, generator=g) * torch.tensor([0.35, 0.35, 0.1])
    return x.clamp_(-1, 1).to(dtype or torch.float32)


class _Trainer:
    """A card's loss, optimiser and batch-norm schedule on ``model``, stepped as the engine's
    ``train_batch`` steps (the recipe read once)."""

    def __init__(self, card, model):
        from .train.optim import build_optimizer
        from .train.recipe import Recipe, build_run_loss

        self.card, self.model = card, model
        self.recipe = r = Recipe.from_card(card)
        self.loss_fn, _ = build_run_loss(card)
        self.optimizer = build_optimizer(r.optimizer, [p for p in model.parameters() if p.requires_grad], r.lr)
        self.step_count = 0

    @property
    def batch_size(self) -> int:
        return self.recipe.queries_per_batch * self.recipe.clouds_per_tuple

    def clouds(self, n: int, seed: int, dtype=None):
        return random_clouds(n, self.recipe.num_points, seed, dtype)

    def step(self, clouds, device) -> float:
        from .train.recipe import bn_decay
        from .train.step import train_step

        r = self.recipe
        if hasattr(self.model, "set_bn_decay"):
            self.model.set_bn_decay(bn_decay(r, self.step_count))
        self.model.train()
        loss = train_step(self.model, self.loss_fn, clouds.to(device), r.queries_per_batch, r.positives, r.negatives)
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.step_count += 1
        return float(loss)


def _trainer(method: str, profile: str, device, dtype=None) -> _Trainer:
    """The card of ``method`` at ``profile`` and its initial network (seed 0) on ``device``."""
    from .catalog import load_card
    from .train.checkpoint import initial_model

    card = load_card("methods", method, profile=profile)
    model = initial_model(card, seed=0).to(device)
    return _Trainer(card, model.to(dtype) if dtype is not None else model)


def _steps(trainer: _Trainer, device, batches: Sequence) -> list[float]:
    """``trainer`` stepped on ``batches`` (clouds on the CPU, moved to ``device``): the losses."""
    return [trainer.step(clouds, device) for clouds in batches]


def _sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def section_machine(device, dry: bool) -> Section:
    import torch

    from . import cuda_mode
    from .provenance import describe_execution, execution

    s = Section("machine", "Machine", ["what", "value"])
    s.rows += [["torch", torch.__version__], ["CUDA build", str(torch.version.cuda)],
               ["device", str(device) + (" (dry mode: no GPU figures)" if dry else "")]]
    if device.type == "cuda":
        s.rows.append(["GPU", torch.cuda.get_device_name(device)])
    cuda_mode.configure(device)
    s.rows.append(["execution record", describe_execution(execution(str(device)))])
    return s


def section_steps(device, methods: Sequence[str], profile: str, steps: int) -> Section:
    import torch

    from .embed import eval_mode

    cuda = device.type == "cuda"
    s = Section("steps", f"Training step and embedding, {profile} profile",
                ["method", "clouds/step", "points", "step (ms, median)", "step, nondeterministic kernels (ms)",
                 "peak memory (MiB)", "embedding (clouds/s)"])

    def median_step(trainer: _Trainer, batches) -> float:
        times = []
        for b in batches:                    # the first is the warm-up
            t0 = time.perf_counter()
            trainer.step(b, device)
            _sync(device)
            times.append(time.perf_counter() - t0)
        return statistics.median(times[1:]) * 1e3

    for m in methods:
        t = _trainer(m, profile, device)
        r = t.recipe
        batches = [t.clouds(t.batch_size, seed=i) for i in range(steps + 1)]
        if cuda:
            torch.cuda.reset_peak_memory_stats(device)
        step_ms = median_step(t, batches)
        peak = torch.cuda.max_memory_allocated(device) / 2**20 if cuda else None
        fast_ms = "–"
        if cuda and torch.are_deterministic_algorithms_enabled():     # the deterministic mode's cost
            torch.use_deterministic_algorithms(False)
            try:
                fast_ms = f"{median_step(t, batches):.1f}"
            finally:
                torch.use_deterministic_algorithms(True)
        clouds = t.clouds(r.eval_batch_size, seed=99).to(device)
        with eval_mode(t.model):
            t.model(clouds)
            _sync(device)
            t0 = time.perf_counter()
            for _ in range(steps):
                t.model(clouds)
            _sync(device)
        rate = r.eval_batch_size * steps / (time.perf_counter() - t0)
        s.rows.append([m, t.batch_size, r.num_points, f"{step_ms:.1f}", fast_ms,
                       "–" if peak is None else f"{peak:.0f}", f"{rate:.0f}"])
    return s


def _no_dropout(model) -> None:
    for mod in model.modules():
        if hasattr(mod, "dropout") and isinstance(mod.dropout, float):
            mod.dropout = 0.0


def section_cpu_vs_device(device, methods: Sequence[str], steps: int) -> Section:
    import torch

    s = Section("cpu-vs-device", f"CPU against the device: {steps} float64 steps from the same weights",
                ["method", "steps", "largest weight difference", "largest loss difference", "verdict"])
    for m in methods:
        cpu = _trainer(m, "smoke", "cpu", torch.float64)
        _no_dropout(cpu.model)
        dev = _Trainer(cpu.card, copy.deepcopy(cpu.model).to(device))
        batches = [cpu.clouds(cpu.batch_size, seed=100 + i, dtype=torch.float64) for i in range(steps)]
        a = _steps(cpu, torch.device("cpu"), batches)
        b = _steps(dev, device, batches)
        diff = max(float((p.detach().cpu() - q.detach()).abs().max()) for p, q in
                   zip(dev.model.state_dict().values(), cpu.model.state_dict().values()) if p.is_floating_point())
        ldiff = max(abs(x - y) for x, y in zip(a, b))
        ok = diff <= TRAJECTORY_TOLERANCE and ldiff <= TRAJECTORY_TOLERANCE
        s.rows.append([m, steps, f"{diff:.2e}", f"{ldiff:.2e}", "agree" if ok else "DIFFER"])
        if not ok:
            s.failed.append(f"{m}: CPU and {device} trajectories differ by {diff:.2e} (tolerance {TRAJECTORY_TOLERANCE:g})")
    return s


def section_repeat(device, methods: Sequence[str], steps: int) -> Section:
    import torch

    from .train.recipe import weights_digest

    det = torch.are_deterministic_algorithms_enabled() or device.type == "cpu"
    mode = "the CPU's kernels" if device.type == "cpu" else ("deterministic" if det else "nondeterministic") + " CUDA kernels"
    s = Section("repeat", f"The same {steps} float32 steps twice ({mode})",
                ["method", "first digest", "second digest", "verdict"])
    for m in methods:
        digests = []
        for _ in range(2):
            torch.manual_seed(0)                 # dropout draws the same on both
            t = _trainer(m, "smoke", device)
            _steps(t, device, [t.clouds(t.batch_size, seed=200 + i) for i in range(steps)])
            digests.append(weights_digest(t.model))
        same = digests[0] == digests[1]
        s.rows.append([m, digests[0][:12], digests[1][:12], "bit-identical" if same else "DIFFER"])
        if not same and det:
            s.failed.append(f"{m}: two deterministic runs on {device} gave other weights")
    return s


def section_attention(device, points: int) -> Section:
    import torch

    from .nn.attention import attention

    s = Section("attention", "Self-attention: torch's SDPA against the chunked path (float32)",
                ["shape (B, N, c, C)", "output difference", "gradient difference", "SDPA (ms)", "chunked (ms)", "verdict"])
    torch.manual_seed(3)
    b, c, cc = 2, 256, 1024
    q, k = (torch.randn(b, points, c, device=device) * 0.05 for _ in range(2))
    v = torch.randn(b, points, cc, device=device)
    g = torch.randn(b, points, cc, device=device)
    out, ms = {}, {}
    for name, sdpa in (("sdpa", True), ("chunked", False)):
        qq, kk, vv = (t.clone().requires_grad_(True) for t in (q, k, v))
        _sync(device)
        t0 = time.perf_counter()
        o = attention(qq, kk, vv, sdpa=sdpa)
        grads = torch.autograd.grad(o, (qq, kk, vv), g)
        _sync(device)
        ms[name] = (time.perf_counter() - t0) * 1e3
        out[name] = (o.detach(), grads)
    od = float((out["sdpa"][0] - out["chunked"][0]).abs().max())
    gd = max(float((x - y).abs().max()) for x, y in zip(out["sdpa"][1], out["chunked"][1]))
    ok = od < 1e-4 and gd < 1e-3
    s.rows.append([f"({b}, {points}, {c}, {cc})", f"{od:.1e}", f"{gd:.1e}", f"{ms['sdpa']:.1f}",
                   f"{ms['chunked']:.1f}", "equal within float32" if ok else "DIFFER"])
    if not ok:
        s.failed.append(f"SDPA and the chunked attention differ by {od:.1e} (output), {gd:.1e} (gradients)")
    return s


def section_ddp(device, data_root: Path, work: Path) -> Section:
    from .train.checkpoint import latest_checkpoint

    s = Section("ddp", "DDP through torchrun (pn_vlad, smoke profile, one epoch)",
                ["ranks", "backend", "exit", "replica digests", "verdict"])
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    gpu = device.type == "cuda"
    for ranks, backend in ((1, "nccl" if gpu else "gloo"), (2, "gloo")):
        out = work / f"ddp-{ranks}"
        env = dict(os.environ, OMP_NUM_THREADS="1", PRBENCH_DIST_BACKEND=backend)   # -q: no bars
        env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1]), env.get("PYTHONPATH", "")])
        cmd = [*torchrun, "--nproc_per_node", str(ranks), "-m", "prbench.cli", "-q", "train", "--method", "pn_vlad",
               "--profile", "smoke", "--synthetic", "--data-root", str(data_root), "--out", str(out),
               "--device", "cuda" if gpu else "cpu", "--threads", "1", "--set", "train.epochs=1",
               "--set", "train.max_queries_per_epoch=8"]
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        digests = []
        if res.returncode == 0:
            _, state = latest_checkpoint(out / "checkpoints")
            digests = state.get("replica_digests") or []
        ok = res.returncode == 0 and len(digests) == ranks and len(set(digests)) == 1
        s.rows.append([ranks, backend, res.returncode, ", ".join(d[:10] for d in digests) or "–",
                       "replicas equal" if ok else "FAILED"])
        if not ok:
            s.failed.append(f"{ranks} rank(s) over {backend}: exit {res.returncode}: {(res.stderr or res.stdout)[-800:]}")
    if not gpu:
        s.notes.append("dry mode: both runs on the CPU over gloo (NCCL needs a GPU)")
    return s


def run_check(*, device: str = "auto", dry: bool = False, methods: Sequence[str] | None = None,
              sections: Sequence[str] = SECTIONS, data_root: Path | None = None, steps: int = 5,
              trajectory_steps: int = 20, work: Path | None = None,
              progress: Callable[[str], None] = lambda s: None) -> list[Section]:
    """Run the check's sections; ``dry`` (or no CUDA): on the CPU at the smoke profile. ``work``:
    where the DDP runs write (default: a temporary folder, removed)."""
    import torch

    from .catalog import METHODS
    from .embed import resolve_device
    from .regress import method_source

    dev = resolve_device("cpu" if dry else device)
    dry = dry or dev.type != "cuda"
    if dry:
        dev = torch.device("cpu")
    methods = list(methods or sorted(n for n in METHODS.names() if method_source(n) == "built-in"))
    profile = "smoke" if dry else "paper"
    out: list[Section] = []
    with tempfile.TemporaryDirectory(prefix="prbench-gpu-check-") as tmp:
        tmp = work or tmp
        for name in sections:
            progress(name)
            t0 = time.perf_counter()
            if name == "machine":
                sec = section_machine(dev, dry)
            elif name == "steps":
                sec = section_steps(dev, methods, profile, 2 if dry else steps)
            elif name == "cpu-vs-device":
                sec = section_cpu_vs_device(dev, methods, trajectory_steps)
                if dry:
                    sec.notes.append("dry mode: the CPU against itself (the code path only; 0 expected)")
            elif name == "repeat":
                sec = section_repeat(dev, methods, trajectory_steps)
            elif name == "attention":
                sec = section_attention(dev, 512 if dry else 4096)
            elif name == "ddp":
                sec = section_ddp(dev, _smoke_tree(data_root), Path(tmp))
            else:
                from .errors import PrbenchError

                raise PrbenchError(f"no section {name!r} in the GPU check", hint=f"one of {', '.join(SECTIONS)}")
            sec.seconds = time.perf_counter() - t0
            out.append(sec)
    return out


def _smoke_tree(data_root: Path | None) -> Path:
    from .data.sources import resolve_source

    return Path(resolve_source(data_root, synthetic=True, size="smoke", seed=0).root)


def report(sections: Sequence[Section], *, dry: bool, command: str) -> str:
    """The check as Markdown: a heading that says what it measured, one table per section."""
    from tabulate import tabulate

    head = "# prbench GPU check" + (" (dry mode: the CPU, smoke sizes; no GPU figures)" if dry else "")
    lines = [head, "", f"`{command}`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
             f"{sum(s.seconds for s in sections):.0f} s in all.", ""]
    failed = [f for s in sections for f in s.failed]
    lines += [f"**{len(failed)} check(s) failed.**" if failed else "Every check passed.", ""]
    for s in sections:
        lines += [f"## {s.title}", "", tabulate(s.rows, headers=s.headers, tablefmt="github"), ""]
        lines += [f"- {n}" for n in s.notes] + [f"- FAILED: {f}" for f in s.failed]
        lines += [f"({s.seconds:.1f} s)", ""]
    return "\n".join(lines)


def ok(sections: Sequence[Section]) -> bool:
    return not any(s.failed for s in sections)


__all__ = ["SECTIONS", "Section", "run_check", "report", "ok", "random_clouds"]
