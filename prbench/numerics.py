"""The numeric platform of a CPU run: which kernels compute it, pinned so that machines agree.

A few hundred training steps with hard-negative mining turn the last bits of a matrix product
into points of recall: the same code, data and seed gave pn_vlad_s 66.22 AR@1 on one machine and
78.72 on the one that made the reference (issue 23). Two libraries choose their kernels by the CPU
they find at run time:

* **MKL** (torch's BLAS on x86-64): its sgemm follows the vector unit unless its conditional
  numerical reproducibility says otherwise; ``MKL_CBWR=COMPATIBLE`` is the one setting that Intel
  documents as giving the same bits on every Intel and compatible processor.
* **ATen's vectorised kernels** (``randn``'s Box-Muller, reductions, activations) come in a
  ``DEFAULT``, ``AVX2`` and ``AVX512`` build, chosen by ``ATEN_CPU_CAPABILITY`` or the CPU; the
  weights a seed initialises already differ between ``DEFAULT`` and ``AVX2``. prbench asks for
  ``avx2`` where the CPU has AVX2 and FMA (nearly every x86-64 CPU since 2015).

oneDNN computes nothing in prbench's networks (every layer is a matrix product; measured with
``ONEDNN_VERBOSE=1`` on soe, pcan and pnpp_vlad training steps), so its ISA is not pinned.

Modes (``PRBENCH_NUMERICS``):

* ``native`` (the default, except for ``prbench regress``): the environment and the CPU decide;
  the fastest kernels, numbers of this numeric platform;
* ``portable`` (``prbench regress``'s default): prbench sets those two variables before torch's
  first kernel, so that a CPU run computes the same bits on any x86-64 machine with AVX2 and FMA.
  It costs MKL's vector kernels: a training step takes 2.0x (SOE-Net) to 2.6x (PN_VLAD) as long
  at the regress and cpu profiles (results/performance.md, "Numeric modes"; results/README.md,
  "Numbers that hold on every machine", measures what it removes).

Whatever the mode, :func:`fingerprint` says what is in force, including a *kernel probe*: the
hash of a few fixed computations through the kernels a training step uses (seeded ``randn``,
matrix products of a network's shapes, a batched product, softmax, exp, log, sigmoid, reductions).
Two processes with the same probe computed those bits identically; the probe is part of a CPU
run's identity (:func:`prbench.provenance.execution`), so a run made on another numeric platform is never
reused as the one asked for, and ``prbench runs --show`` and the tables' captions name it.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
import os
import platform
import sys

log = logging.getLogger("prbench.numerics")

ENV = "PRBENCH_NUMERICS"
MODES = ("portable", "native")
DEFAULT_MODE = "native"
#: what the portable mode sets (ATEN_CPU_CAPABILITY only where the CPU has AVX2 and FMA)
PORTABLE_MKL = "COMPATIBLE"
PORTABLE_ATEN = "avx2"
#: the variables that choose a CPU's kernels, recorded with every CPU run
KNOBS = ("MKL_CBWR", "ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")

#: what :func:`pin` did, for the fingerprint: mode, whether torch was imported before it, what it set
_PINNED: dict = {}


def requested_mode() -> str:
    """``PRBENCH_NUMERICS`` (default ``native``); a clear error for another value."""
    mode = os.environ.get(ENV, "").strip().lower() or DEFAULT_MODE
    if mode not in MODES:
        from .errors import PrbenchError

        raise PrbenchError(f"{ENV}={os.environ[ENV]!r} is not a numeric mode",
                           hint=f"set it to one of {', '.join(MODES)} (portable: the same bits on every "
                                f"x86-64 machine with AVX2; native: this machine's fastest kernels), or unset it")
    return mode


def _cpu_has_avx2_fma() -> bool:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return {"avx2", "fma"} <= flags
    except OSError:
        pass
    return False


def pin(mode: str | None = None) -> dict:
    """Apply a numeric mode: ``mode``, else ``PRBENCH_NUMERICS`` (default ``native``). ``import
    prbench`` calls it with the environment's choice; a command that needs another default (``prbench
    regress``: portable) calls it again before torch is imported, and ``PRBENCH_NUMERICS`` still
    wins. MKL reads ``MKL_CBWR`` at its first call and ATen its capability at its first kernel, so a
    process that imported torch keeps the mode it has (a call for another one is logged and
    ignored), and one that imported torch before prbench gets the mode it asked for only if no
    kernel ran yet: :func:`fingerprint` then says so. Returns what is in force: the mode, whether
    torch was imported first, what it overrode."""
    if mode is None or os.environ.get(ENV, "").strip():
        try:
            mode = requested_mode()
        except Exception as e:   # a bad value fails where it is used (fingerprint), with the message
            _PINNED.clear()
            _PINNED.update(mode="invalid", error=str(e))
            return _PINNED
    if mode not in MODES:
        raise ValueError(f"numeric mode {mode!r}: one of {', '.join(MODES)}")
    if _PINNED.get("mode") == mode:
        return _PINNED
    torch_first = "torch" in sys.modules
    if torch_first and _PINNED.get("mode") in MODES:
        # the kernels may be chosen already: a process keeps one mode (and so one run identity)
        log.info("numeric mode %s kept: torch was imported before %s was asked for (set %s=%s before "
                 "starting Python to use it)", _PINNED["mode"], mode, ENV, mode)
        return _PINNED
    for k, old in (_PINNED.get("overridden") or {}).items():     # undo another mode's settings
        if old is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = old
    set_now: dict = {}
    if mode == "portable":
        wanted = {"MKL_CBWR": PORTABLE_MKL}
        if _cpu_has_avx2_fma():
            wanted["ATEN_CPU_CAPABILITY"] = PORTABLE_ATEN
        for k, v in wanted.items():
            if os.environ.get(k) != v:
                set_now[k] = os.environ.get(k)
                os.environ[k] = v
    _PINNED.clear()
    _PINNED.update(mode=mode, torch_first=torch_first, overridden=set_now)
    _probe.cache_clear()
    return _PINNED


#: the probe's computations, by name; each runs through a kernel family a training step uses
def _probe_parts() -> dict[str, bytes]:
    import torch

    g = torch.Generator().manual_seed(1234)
    # inputs from integers, not from randn, so that a change of the random kernels shows in
    # ``randn`` alone and not in every part
    def grid(*shape: int) -> torch.Tensor:
        n = math.prod(shape)
        return (((torch.arange(n, dtype=torch.float64) * 0.6180339887) % 1.0) * 2.0 - 1.0).float().reshape(shape)

    x, w, b = grid(1037, 67), grid(35, 67), grid(35)
    small = grid(24, 16)
    parts = {
        "randn": torch.randn(4099, generator=g),
        "rand": torch.rand(1031, generator=g),
        "linear": torch.nn.functional.linear(x, w, b),                    # sgemm, a layer's shape
        "linear_small": torch.nn.functional.linear(small, grid(7, 16)),   # sgemm, a head's shape
        "matmul_t": x.t() @ x[:, :35],                                    # sgemm, a weight gradient
        "bmm": torch.bmm(grid(9, 33, 17), grid(9, 17, 29)),
        "softmax": torch.softmax(x, dim=1),
        "exp_log": torch.exp(x[:, :33]) + torch.log1p(x[:, 34:].abs()),
        "sigmoid_tanh": torch.sigmoid(x) * torch.tanh(x),
        "sum_mean_var": torch.cat([x.sum(0), x.mean(1), x.var(0), (x * x).sum(1).sqrt()]),
        "max_norm": torch.cat([x.amax(0), torch.nn.functional.normalize(x, dim=1).reshape(-1)[:999]]),
    }
    return {k: v.detach().contiguous().numpy().tobytes() for k, v in parts.items()}


@functools.lru_cache(maxsize=1)
def _probe() -> tuple[str, dict[str, str]]:
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)      # the probe is of the kernels, not of the thread count (recorded apart)
    try:
        parts = _probe_parts()
    finally:
        torch.set_num_threads(threads)
    h = hashlib.sha256()
    for k in sorted(parts):
        h.update(k.encode())
        h.update(parts[k])
    return h.hexdigest()[:10], {k: hashlib.sha256(v).hexdigest()[:8] for k, v in sorted(parts.items())}


def fingerprint() -> dict:
    """The numeric platform of this process's CPU kernels: the mode, the CPU architecture, ATen's
    capability in force, the kernel variables, and the probe (with one hash per part, so that two
    platforms' difference can be located). ``identity_part`` is what enters a run identity."""
    import torch

    state = pin()
    if state.get("mode") == "invalid":
        requested_mode()          # raises the clear error
    probe, parts = _probe()
    env = {k: os.environ[k] for k in KNOBS if os.environ.get(k)}
    return {
        "mode": state["mode"],
        # portable asked for after torch was imported: in force only if no kernel ran before (the
        # probe says which kernels were in force)
        "late": bool(state.get("torch_first") and state["mode"] == "portable"),
        "machine": platform.machine(),
        "aten": torch.backends.cpu.get_cpu_capability(),
        "env": env,
        "probe": probe,
        "probe_parts": parts,
        "torch": torch.__version__,
    }


def identity_part() -> dict:
    """What of :func:`fingerprint` decides a CPU run's bits (for :func:`prbench.provenance.execution`):
    the mode, ATen's capability and the probe. The probe is what decides; the other two say in
    words what the probe is of."""
    fp = fingerprint()
    return {"mode": fp["mode"], "aten": fp["aten"], "probe": fp["probe"]}


def describe(numerics: dict | None) -> str:
    """One line for ``prbench runs --show`` and the tables' captions."""
    if not numerics:
        return "not recorded (a run made before prbench recorded its numeric platform)"
    env = numerics.get("env")
    knobs = ", ".join(f"{k}={v}" for k, v in env.items()) if isinstance(env, dict) and env else ""
    parts = [str(numerics.get("mode", "?")) + (" (asked for after torch was imported)" if numerics.get("late") else ""),
             f"ATen {numerics.get('aten', '?')}"]
    if knobs:
        parts.append(knobs)
    parts.append(f"kernel probe {numerics.get('probe', '?')}")
    return ", ".join(parts)


def differing_parts(a: dict | None, b: dict | None) -> list[str]:
    """The probe parts in which two fingerprints differ (empty when either lacks them)."""
    pa, pb = (a or {}).get("probe_parts") or {}, (b or {}).get("probe_parts") or {}
    return sorted(k for k in set(pa) & set(pb) if pa[k] != pb[k])
