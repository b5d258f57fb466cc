"""What a training run returns and raises (:class:`TrainResult`, :class:`TrainingDiverged`,
:class:`TrainingInterrupted`) and records as it goes, as types: an epoch's statistics (:class:`EpochStats`,
whose :meth:`~EpochStats.entry` is an epoch of ``history.json``), the training curve
(:class:`TrainingCurve`) and the random states a checkpoint carries (:func:`rng_states`). Each
has a ``state_dict`` in the checkpoint's layout (``epoch_stats``, ``curve``/``curve_acc``,
``rng``), so checkpoints written before these types resume as they are."""

from __future__ import annotations

import random
import signal
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import PrbenchError

#: the training curve (history.json "curve"): the mean loss of each block of this many steps
CURVE_STEPS = 32


class TrainingDiverged(PrbenchError):
    """The training loss became NaN or infinite."""


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; a checkpoint was saved first."""

    def __init__(self, signum: int, checkpoint: Path | None):
        self.signum = signum
        self.checkpoint = checkpoint
        super().__init__(f"interrupted by {signal.Signals(signum).name}; checkpoint {checkpoint}")


@dataclass
class TrainResult:
    """What :func:`train` returns: the trained model (eval mode), the final checkpoint, the
    per-epoch history and the number of optimiser steps taken."""

    model: torch.nn.Module
    checkpoint: Path | None
    history: list[dict]
    steps: int
    complete: bool = True
    validation: list[dict] = field(default_factory=list)


@dataclass
class EpochStats:
    """The running statistics of the epoch in progress."""

    loss_sum: float = 0.0
    steps: int = 0
    skipped_batches: int = 0
    faulty_tuples: dict[str, int] = field(default_factory=dict)   # reason -> batches skipped for it
    clouds: int = 0
    data_seconds: float = 0.0          # sampling, mining's query embedding, loading, rotation
    model_seconds: float = 0.0         # forward, backward, the optimiser's update
    mining_seconds: float = 0.0
    validation_seconds: float = 0.0
    seconds: float = 0.0               # wall time of the epoch so far (kept across a resume)
    mining_refreshes: int = 0

    def skipped(self, fault: str | None) -> None:
        """A batch skipped: faulty here (``fault``, the reason) or on another rank (None)."""
        self.skipped_batches += 1
        if fault is not None:
            self.faulty_tuples[fault] = self.faulty_tuples.get(fault, 0) + 1

    def stepped(self, loss: float, clouds: int, data_seconds: float, model_seconds: float) -> None:
        self.loss_sum += loss
        self.steps += 1
        self.clouds += clouds
        self.data_seconds += data_seconds
        self.model_seconds += model_seconds

    @property
    def busy(self) -> float:
        return self.data_seconds + self.model_seconds

    @property
    def clouds_per_second(self) -> float | None:
        return self.clouds / self.busy if self.busy > 0 else None

    def faults(self) -> str:
        return ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in sorted(self.faulty_tuples.items()))

    def entry(self, epoch: int, *, validation_loss: float | None, lr: float, bn_decay: float) -> dict:
        """The epoch's entry of ``history.json`` (and of the run manifest's history)."""
        return {
            "epoch": epoch,
            "train_loss": self.loss_sum / self.steps if self.steps else None,
            "validation_loss": validation_loss,
            "steps": self.steps,
            "clouds": self.clouds,
            "skipped_batches": self.skipped_batches,
            "faulty_tuples": dict(self.faulty_tuples),
            "lr": lr,
            "bn_decay": bn_decay,
            "seconds": self.seconds,
            "clouds_per_second": self.clouds_per_second,
            "seconds_per_step": self.busy / self.steps if self.steps else None,
            "data_seconds": self.data_seconds,
            "model_seconds": self.model_seconds,
            "mining_seconds": self.mining_seconds,
            "mining_refreshes": self.mining_refreshes,
            "validation_seconds": self.validation_seconds,
        }

    def state_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_state(cls, state: dict) -> "EpochStats":
        known = {f.name for f in fields(cls)}
        return cls(**{k: (dict(v) if k == "faulty_tuples" else v) for k, v in state.items() if k in known})


@dataclass
class TrainingCurve:
    """The mean training loss of every block of :data:`CURVE_STEPS` steps."""

    points: list[dict] = field(default_factory=list)    # {"step", "epoch", "loss"}
    total: float = 0.0                                  # the block in progress: its loss sum and steps
    count: int = 0

    def add(self, loss: float, step: int, epoch: int) -> None:
        """The loss of the step that made the global step ``step``."""
        self.total += loss
        self.count += 1
        if step % CURVE_STEPS == 0:
            self.points.append({"step": step, "epoch": epoch, "loss": self.total / self.count})
            self.total, self.count = 0.0, 0

    def state_dict(self) -> dict:
        return {"curve": list(self.points), "curve_acc": [self.total, self.count]}

    @classmethod
    def from_state(cls, state: dict) -> "TrainingCurve":
        total, count = state.get("curve_acc", [0.0, 0])
        return cls(list(state.get("curve", [])), float(total), int(count))


def rng_states(device: torch.device, sampler: np.random.Generator) -> dict:
    """Every random state the loop draws from (Python, numpy's global, torch's, CUDA's, the
    engine's sampler), as ``torch.load(weights_only=True)`` reads it back."""
    mt = np.random.get_state()
    return {
        "python": random.getstate(),
        "numpy": [mt[0], torch.from_numpy(np.asarray(mt[1]).astype(np.int64)), int(mt[2]), int(mt[3]),
                  float(mt[4])],
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
        "sampler": sampler.bit_generator.state,
    }


def set_rng_states(states: dict, device: torch.device, sampler: np.random.Generator) -> None:
    random.setstate(_as_tuple(states["python"]))
    n = states["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    torch.set_rng_state(states["torch"])
    if states.get("cuda") is not None and device.type == "cuda":
        torch.cuda.set_rng_state(states["cuda"], device)
    sampler.bit_generator.state = states["sampler"]


def _as_tuple(x: Any) -> Any:
    return tuple(_as_tuple(v) for v in x) if isinstance(x, (list, tuple)) else x
