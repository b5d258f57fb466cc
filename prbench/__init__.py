"""prbench: a benchmark suite for LiDAR point-cloud place recognition.

The public API is small and imports lazily (``import prbench`` does not import torch)::

    import prbench
    model = prbench.build_model("soe", profile="paper")          # (B, N, 3) -> (B, 256)
    loss = prbench.build_loss("hphn_quadruplet", margin=0.5)
    result = prbench.average_recall(database, queries, query_sets)
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# the CPU kernels' numeric platform, set before torch is imported (prbench/numerics.py): with
# PRBENCH_NUMERICS unset, every x86-64 machine with AVX2 computes a CPU run's bits alike
from . import cuda_mode as _cuda_mode, numerics as _numerics

_numerics.pin()
# cuBLAS's deterministic workspace, read when CUDA starts (prbench/cuda_mode.py)
_cuda_mode.set_workspace()

_LAZY = {
    "build_model": "prbench.models",
    "build_loss": "prbench.losses",
    "average_recall": "prbench.evaluate",
    "load_card": "prbench.catalog",
    "METHODS": "prbench.catalog",
    "BLOCKS": "prbench.catalog",
    "LOSSES": "prbench.catalog",
    "MINERS": "prbench.catalog",
    "DATASETS": "prbench.catalog",
    "TABLES": "prbench.catalog",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'prbench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
