"""The processes a run trains in: the process group, when there is one (``torchrun``, or one the
caller initialised: ranks, sums and gathers across them, rank 0's buffers broadcast to every
replica), and SIGINT/SIGTERM, which finish the step and checkpoint before stopping."""

from __future__ import annotations

import logging
import os
import signal
import threading
from typing import Any, Sequence

import numpy as np
import torch

from ..embed import resolve_device


log = logging.getLogger("prbench.train")


class _Dist:
    """The process group, when there is one (torchrun, or initialised by the caller)."""

    def __init__(self, device_pref: Any) -> None:
        import torch.distributed as dist

        self.dist = dist
        self.owns = False
        env_world = int(os.environ.get("WORLD_SIZE", "1"))
        if dist.is_available() and not dist.is_initialized() and env_world > 1:
            cuda = torch.cuda.is_available() and str(device_pref or "auto") != "cpu"
            dist.init_process_group("nccl" if cuda else "gloo")
            self.owns = True
        self.enabled = dist.is_available() and dist.is_initialized()
        self.world = dist.get_world_size() if self.enabled else 1
        self.rank = dist.get_rank() if self.enabled else 0
        self.local_rank = int(os.environ.get("LOCAL_RANK", self.rank)) if self.enabled else 0

    def device(self, pref: Any) -> torch.device:
        dev = resolve_device(pref)
        if self.enabled and dev.type == "cuda" and dev.index is None:
            dev = torch.device("cuda", self.local_rank % torch.cuda.device_count())
        return dev

    def wrap(self, model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
        """``model`` in DDP when there is a process group (itself otherwise). Buffers are not
        broadcast by DDP: the engine broadcasts them at the start of every step (the plain and the
        chunked path) and before every checkpoint, so the replicas stay identical."""
        if not self.enabled:
            return model
        from torch.nn.parallel import DistributedDataParallel as DDP

        ids = [device.index] if device.type == "cuda" else None
        return DDP(model, device_ids=ids, broadcast_buffers=False)

    def sum(self, values: Sequence[float], device: torch.device) -> list[float]:
        if not self.enabled:
            return [float(v) for v in values]
        dev = device if self.dist.get_backend() == "nccl" else torch.device("cpu")
        t = torch.tensor([float(v) for v in values], dtype=torch.float64, device=dev)
        self.dist.all_reduce(t)
        return t.cpu().tolist()

    def gather_objects(self, obj: Any) -> list[Any]:
        if not self.enabled:
            return [obj]
        out: list[Any] = [None] * self.world
        self.dist.all_gather_object(out, obj)
        return out

    def gather_rows(self, rows: np.ndarray, total: int) -> np.ndarray:
        """Concatenate each rank's block of rows (rank order)."""
        if not self.enabled:
            return rows
        parts = self.gather_objects(rows)
        out = np.concatenate(parts)
        assert len(out) == total
        return out

    def broadcast_buffers(self, model: torch.nn.Module) -> None:
        """Every rank takes rank 0's buffers (BatchNorm running statistics), one collective per dtype."""
        if not self.enabled:
            return
        from torch._utils import _flatten_dense_tensors, _unflatten_dense_tensors

        groups: dict = {}
        for b in model.buffers():
            groups.setdefault(b.dtype, []).append(b)
        for bufs in groups.values():
            flat = _flatten_dense_tensors([b.detach() for b in bufs])
            self.dist.broadcast(flat, src=0)
            with torch.no_grad():
                for b, v in zip(bufs, _unflatten_dense_tensors(flat, bufs)):
                    b.copy_(v)

    def close(self) -> None:
        if self.owns and self.dist.is_initialized():
            self.dist.destroy_process_group()


# -- signals and processes -------------------------------------------------------------------------

class _Signals:
    """SIGINT/SIGTERM set a flag the loop checks between steps; a second one aborts at once."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_Signals":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum
        log.warning("%s: finishing this step and saving a checkpoint (again to abort without saving)",
                    signal.Signals(signum).name)

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
