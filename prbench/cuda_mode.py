"""How a CUDA run computes: deterministic kernels, float32 matrix precision, and the record of both.

On a GPU the same seed gives the same weights only if every kernel is deterministic. prbench's
networks gather points (``index_select`` with ball-query padding, overlapping neighbourhoods, the
S8N slots, the three-NN interpolation) and scatter gradients back (the T-Net max's ``index_add_``):
on CUDA their backward passes are float atomics, whose order changes from run to run, unless
``torch.use_deterministic_algorithms(True)`` selects the sorted, deterministic kernels. cuBLAS is
deterministic only with a fixed workspace (``CUBLAS_WORKSPACE_CONFIG``), read once, when cuBLAS
starts. And TF32 (10-bit mantissas in float32 matrix products and convolutions) is a precision,
not a speed setting: it is pinned off, and what is in force is recorded.

* ``PRBENCH_CUDA_DETERMINISTIC`` (``1``, the default; ``0`` lets CUDA pick its fastest kernels):
  the mode of a CUDA run, part of its identity, so a run made one way is never reused as the other.
* :func:`set_workspace` (called by ``import prbench``, before torch) sets
  ``CUBLAS_WORKSPACE_CONFIG=:4096:8`` where it is unset; :func:`configure` refuses a deterministic
  run whose CUDA started without it (torch was imported and CUDA used before prbench).
* :func:`record` is what the execution record keeps for a CUDA run (the CUDA build, the matrix
  precision, cuDNN's TF32, the mode); :func:`cpu_record` what a CPU run adds, only where it is not
  the default (a ``medium`` float32 matmul precision lets oneDNN use bfloat16 on a CPU too).
"""

from __future__ import annotations

import os

ENV = "PRBENCH_CUDA_DETERMINISTIC"
WORKSPACE_ENV = "CUBLAS_WORKSPACE_CONFIG"
#: cuBLAS's documented deterministic workspace (8 buffers of 4 MiB)
WORKSPACE = ":4096:8"
#: the workspace values cuBLAS documents as deterministic
DETERMINISTIC_WORKSPACES = (":4096:8", ":16:8")


def deterministic_requested() -> bool:
    """``PRBENCH_CUDA_DETERMINISTIC`` (default on); a clear error for another value."""
    raw = os.environ.get(ENV, "").strip().lower()
    if raw in ("", "1", "true", "yes", "on"):
        return True
    if raw in ("0", "false", "no", "off"):
        return False
    from .errors import PrbenchError

    raise PrbenchError(f"{ENV}={os.environ[ENV]!r} is not a switch",
                       hint="set it to 1 (deterministic CUDA kernels, the default) or 0 (CUDA's fastest "
                            "kernels, runs that differ from one another), or unset it")


def set_workspace() -> None:
    """``CUBLAS_WORKSPACE_CONFIG`` for deterministic cuBLAS, where the user set none: before torch
    is imported, so it is in place whenever cuBLAS starts (a no-op on a machine without CUDA)."""
    if WORKSPACE_ENV not in os.environ:
        try:
            if deterministic_requested():
                os.environ[WORKSPACE_ENV] = WORKSPACE
        except Exception:         # a bad switch is reported where a run starts (configure)
            pass


def configure(device) -> dict:
    """Set up a run on ``device``: on CUDA the deterministic mode (or not, by
    ``PRBENCH_CUDA_DETERMINISTIC``), TF32 off in matrix products and cuDNN; returns :func:`record`.
    A CPU device is left as it is (its kernels are ``prbench.numerics``' job)."""
    import torch

    dev = torch.device(device)
    det = deterministic_requested()     # a bad value is named on any device, not first on a GPU
    if dev.type != "cuda":
        return {}
    if det and os.environ.get(WORKSPACE_ENV) not in DETERMINISTIC_WORKSPACES:
        from .errors import PrbenchError

        raise PrbenchError(f"a deterministic CUDA run needs {WORKSPACE_ENV}={WORKSPACE} before cuBLAS starts; "
                           f"it is {os.environ.get(WORKSPACE_ENV)!r}",
                           hint=f"export {WORKSPACE_ENV}={WORKSPACE} (prbench sets it when it is imported before "
                                f"torch uses CUDA), or {ENV}=0 for CUDA's nondeterministic kernels")
    torch.use_deterministic_algorithms(det)
    torch.backends.cudnn.deterministic = det
    torch.backends.cudnn.benchmark = False
    # pinned: TF32 is a precision, not a speed-up (torch's fp32_precision settings where it has
    # them: mixing them with the older allow_tf32 flags makes torch refuse to report either)
    if hasattr(torch.backends.cuda.matmul, "fp32_precision"):
        torch.backends.cuda.matmul.fp32_precision = "ieee"
        torch.backends.cudnn.conv.fp32_precision = "ieee"
    else:                                            # pragma: no cover - torch before 2.9
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
    return record(dev)


def record(device) -> dict:
    """A CUDA run's part of its execution record: the CUDA build of torch, the float32 matrix
    precision in force, cuDNN's TF32 and the determinism mode (what it is now, not what was asked:
    a plugin that changes the precision changes the record)."""
    import torch

    return {"cuda": torch.version.cuda, "torch_build": torch.__version__,
            "matmul_precision": _matmul_precision(),
            "cudnn_tf32": _cudnn_tf32(),
            "deterministic": bool(torch.are_deterministic_algorithms_enabled())}


def cpu_record() -> dict:
    """What a CPU run's record adds: the float32 matrix precision, only where it is not ``highest``
    (the default; so every earlier CPU run keeps its identity)."""
    precision = _matmul_precision()
    return {} if precision == "highest" else {"matmul_precision": precision}


def _matmul_precision() -> str:
    """``highest``, ``high`` or ``medium`` (torch's float32 matmul precision now)."""
    import torch

    try:
        return torch.get_float32_matmul_precision()
    except RuntimeError:     # the legacy and new settings mixed (by a plugin): the CUDA setting
        return {"ieee": "highest", "tf32": "high", "bf16": "medium"}.get(
            torch.backends.cuda.matmul.fp32_precision, torch.backends.cuda.matmul.fp32_precision)


def _cudnn_tf32() -> bool:
    import torch

    conv = getattr(getattr(torch.backends.cudnn, "conv", None), "fp32_precision", None)
    return conv == "tf32" if conv is not None else bool(torch.backends.cudnn.allow_tf32)


def describe(ex: dict) -> str:
    """The CUDA part of an execution record in words."""
    if "deterministic" not in ex:
        return ""
    tf32 = "TF32 on" if ex.get("matmul_precision") != "highest" or ex.get("cudnn_tf32") else "no TF32"
    return (f", CUDA {ex.get('cuda')}, {'deterministic' if ex['deterministic'] else 'nondeterministic'} "
            f"kernels, float32 matmul {ex.get('matmul_precision')} ({tf32})")


__all__ = ["ENV", "WORKSPACE", "WORKSPACE_ENV", "deterministic_requested", "set_workspace", "configure",
           "record", "cpu_record", "describe"]
