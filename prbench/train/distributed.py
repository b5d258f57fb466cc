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

from .. import cuda_mode
from ..embed import resolve_device
from ..errors import PrbenchError


log = logging.getLogger("prbench.train")


class _Dist:
    """The process group, when there is one (torchrun, or initialised by the caller).

    On CUDA each rank is bound to its GPU, ``cuda:LOCAL_RANK``, before the group exists
    (``torch.cuda.set_device`` and ``init_process_group(device_id=...)``): the object collectives
    (the checkpoints' and mining refreshes' gathers) put their tensors on the current device, which
    torch leaves at ``cuda:0`` on every rank unless the caller sets it. Under torchrun (``WORLD_SIZE``
    > 1: every rank has the same command line) an explicit ``cuda:N`` is refused: it would put every
    rank on GPU N."""

    def __init__(self, device_pref: Any) -> None:
        import torch.distributed as dist

        self.dist = dist
        self.owns = False
        env_world = int(os.environ.get("WORLD_SIZE", "1"))
        # one rank makes a group only when a backend is asked for (the GPU check's one-rank NCCL run)
        asked = env_world == 1 and BACKEND_ENV in os.environ and "LOCAL_RANK" in os.environ
        if dist.is_available() and not dist.is_initialized() and (env_world > 1 or asked):
            cuda = torch.cuda.is_available() and str(device_pref or "auto") != "cpu"
            _refuse_one_gpu_for_all(device_pref, env_world)
            backend = process_backend(cuda)
            if cuda:
                local = bind_local_gpu(int(os.environ.get("LOCAL_RANK", "0")))
                dist.init_process_group(backend, **({"device_id": local} if backend == "nccl" else {}))
            else:
                dist.init_process_group(backend)
            self.owns = True
        self.enabled = dist.is_available() and dist.is_initialized()
        self.world = dist.get_world_size() if self.enabled else 1
        self.rank = dist.get_rank() if self.enabled else 0
        self.local_rank = int(os.environ.get("LOCAL_RANK", self.rank)) if self.enabled else 0

    def device(self, pref: Any) -> torch.device:
        """The rank's device: ``cuda:LOCAL_RANK`` for ``cuda``/``auto``; an explicit ``cuda:N`` only
        in a group the caller made (each rank names its own), and made current there too."""
        dev = resolve_device(pref)
        if self.enabled and dev.type == "cuda":
            if dev.index is None:
                dev = torch.device("cuda", self.local_rank % torch.cuda.device_count())
            if torch.cuda.current_device() != dev.index:    # a group the caller made, unbound
                torch.cuda.set_device(dev)
        cuda_mode.configure(dev)      # deterministic kernels, TF32 off (a no-op on the CPU)
        return dev

    def wrap(self, model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
        """``model`` in DDP when there is a process group (itself otherwise). Buffers are not
        broadcast by DDP: the engine broadcasts them at the start of every step (the plain and the
        chunked path) and before every checkpoint, so the replicas stay identical."""
        if not self.enabled:
            return model
        from torch.nn.parallel import DistributedDataParallel as DDP

        refuse_sync_batchnorm(model)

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


#: the process group's backend, where the default (NCCL on CUDA, gloo on the CPU) is not wanted:
#: gloo lets two ranks share one GPU (the GPU check's two-rank run), which NCCL refuses
BACKEND_ENV = "PRBENCH_DIST_BACKEND"


def process_backend(cuda: bool) -> str:
    raw = os.environ.get(BACKEND_ENV, "").strip().lower()
    if not raw:
        return "nccl" if cuda else "gloo"
    if raw not in ("nccl", "gloo") or (raw == "nccl" and not cuda):
        raise PrbenchError(f"{BACKEND_ENV}={raw!r} is not a backend for a {'CUDA' if cuda else 'CPU'} run",
                           hint="gloo (CPU or CUDA), nccl (CUDA only), or unset it")
    return raw


def bind_local_gpu(local_rank: int) -> torch.device:
    """``cuda:local_rank`` (modulo the GPUs present), made the current device of this process."""
    dev = torch.device("cuda", local_rank % torch.cuda.device_count())
    torch.cuda.set_device(dev)
    return dev


def _refuse_one_gpu_for_all(device_pref: Any, world: int) -> None:
    dev = str(device_pref or "auto")
    if world > 1 and dev.startswith("cuda:"):
        raise PrbenchError(f"--device {dev} with {world} ranks would put every rank on GPU {dev[5:]}",
                           hint="pass --device cuda (or auto): rank r takes cuda:LOCAL_RANK; to choose the "
                                "GPUs, set CUDA_VISIBLE_DEVICES for torchrun")


def refuse_sync_batchnorm(model: torch.nn.Module) -> None:
    """prbench keeps the one-GPU recipe's per-rank batch norm under DDP (each rank normalises its
    own clouds, rank 0's running statistics broadcast): a model converted to ``SyncBatchNorm``
    would normalise over every rank's clouds, another recipe under the same card."""
    synced = [n for n, m in model.named_modules() if isinstance(m, torch.nn.SyncBatchNorm)]
    if synced:
        raise PrbenchError(f"the model has SyncBatchNorm layers ({', '.join(synced[:3])}"
                           f"{', ...' if len(synced) > 3 else ''}); prbench trains with per-rank batch norm, "
                           "as the one-GPU recipes", hint="do not convert the model with "
                           "torch.nn.SyncBatchNorm.convert_sync_batchnorm (docs/training.md, 'Devices')")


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
