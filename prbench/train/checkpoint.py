"""Checkpoint files (a header with the format and a SHA-256, then a ``torch.save`` payload read
with ``weights_only=True``), and the networks built from cards and checkpoints: the one a run
starts from (:func:`initial_model`), the one it ended with (:func:`load_checkpoint`)."""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import __version__
from ..cards import Card
from ..errors import PrbenchError
from ..atomic import atomic_save

from .recipe import model_hash, same_loss
from .step import _seed_everything

log = logging.getLogger("prbench.train")


#: bump when the checkpoint layout changes; older checkpoints are then refused
CHECKPOINT_FORMAT = 1
_MAGIC = b"PRBENCH-CHECKPOINT\n"


class CheckpointError(PrbenchError):
    """A checkpoint that cannot be used: corrupt, truncated, another format or another card."""


# -- checkpoints ---------------------------------------------------------------------------------

def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` atomically with a header holding the format and a SHA-256 of the body."""
    buf = io.BytesIO()
    torch.save(payload, buf)
    blob = buf.getbuffer()
    header = _MAGIC + f"{CHECKPOINT_FORMAT} {len(blob)} {hashlib.sha256(blob).hexdigest()}\n".encode()

    def write(f) -> None:
        f.write(header)
        f.write(blob)

    atomic_save(path, write)
    return Path(path)


def read_checkpoint(path: str | os.PathLike, map_location: Any = "cpu") -> dict:
    """A checkpoint's payload, verified (format, length, SHA-256) and loaded without executing
    code (``torch.load(weights_only=True)``); :class:`CheckpointError` says what is wrong."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path}: {e.strerror or e}") from None
    if not data.startswith(_MAGIC):
        raise CheckpointError(f"{path} is not a prbench checkpoint (no header)",
                              hint="prbench writes checkpoints under <out>/checkpoints/step-*.ckpt")
    end = data.find(b"\n", len(_MAGIC))
    try:
        fmt, length, digest = data[len(_MAGIC):end].decode("ascii").split()
        fmt_i, length_i = int(fmt), int(length)
    except (ValueError, UnicodeDecodeError):
        raise CheckpointError(f"{path}: damaged checkpoint header") from None
    if fmt_i != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} has checkpoint format {fmt_i}; this prbench ({__version__}) "
                              f"reads format {CHECKPOINT_FORMAT}",
                              hint="retrain with this version, or use the prbench that wrote it")
    body = memoryview(data)[end + 1:]
    if len(body) != length_i:
        raise CheckpointError(f"{path} is truncated: {len(body)} of {length_i} bytes",
                              hint="the previous checkpoint is used when there is one")
    if hashlib.sha256(body).hexdigest() != digest:
        raise CheckpointError(f"{path} is corrupt: its SHA-256 does not match its header")
    try:
        return torch.load(io.BytesIO(body), map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise CheckpointError(f"{path} cannot be loaded: {type(e).__name__}: {e}") from None


def _checkpoint_files(folder: Path) -> list[Path]:
    return sorted(folder.glob("step-*.ckpt"), key=lambda p: p.name, reverse=True)


def latest_checkpoint(folder: str | os.PathLike, map_location: Any = "cpu",
                      set_aside: bool = True) -> tuple[Path, dict] | None:
    """The newest readable checkpoint in ``folder`` and its payload; unreadable newer ones are
    reported (warning) and renamed ``*.corrupt`` (when ``set_aside``). None if there is none."""
    folder = Path(folder)
    for path in _checkpoint_files(folder):
        try:
            return path, read_checkpoint(path, map_location)
        except CheckpointError as e:
            log.warning("skipping checkpoint: %s", e.message)
            if set_aside:
                with contextlib.suppress(OSError):
                    path.rename(path.with_suffix(".corrupt"))
    return None


def check_owner(path: Path, state: dict, *, card: Card, card_hash: str, data_hash: str, loss_record: dict,
                seed: int, out_dir: Path) -> None:
    """A checkpoint about to be resumed belongs to this run: its card, training data, loss and seed
    (a :class:`CheckpointError` that names the difference and the way out, otherwise)."""
    if state.get("card_hash") != card_hash:
        raise CheckpointError(
            f"{path} belongs to a run with another card than {card.name!r} "
            f"(profile {card.profile}, overrides {card.overrides})",
            hint=f"use another output folder, or --no-resume to start {out_dir} afresh")
    if state.get("data_hash") != data_hash:
        raise CheckpointError(f"{path} was trained on other training data (hash "
                              f"{state.get('data_hash')} != {data_hash})",
                              hint="use another output folder, or --no-resume")
    if not same_loss(state.get("loss"), loss_record):
        raise CheckpointError(f"{path} was trained with another loss ({state['loss'].get('repr')}) "
                              f"than this run's ({loss_record.get('repr')})",
                              hint="use another output folder, or --no-resume")
    if int(state.get("seed", seed)) != seed:
        raise CheckpointError(f"{path} was trained with seed {state.get('seed')}, not {seed}",
                              hint="use the same --seed, another output folder, or --no-resume")


def _card_from_payload(state: dict) -> Card:
    return Card("method", state["card_name"], Path(state.get("card_path", "")), state["card"],
                state.get("profile"), list(state.get("overrides", [])))


def _build_model(card: Card) -> torch.nn.Module:
    from ..models import build_model

    return build_model(card)


def initial_model(card: Card, seed: int = 0) -> torch.nn.Module:
    """The network a run of ``card`` with ``seed`` starts from, before its first step (the same
    weights and running statistics as the engine's), in eval mode: the untrained baseline of the
    learning table. The global random states are left as they were."""
    with torch.random.fork_rng(devices=[]):
        py, npstate = random.getstate(), np.random.get_state()
        try:
            _seed_everything(seed)
            model = _build_model(card)
        finally:
            random.setstate(py)
            np.random.set_state(npstate)
    return model.eval()


@torch.no_grad()
def calibrate_batch_norms(model: torch.nn.Module, batches) -> torch.nn.Module:
    """Set every batch norm's running statistics to the average of its batch statistics over
    ``batches`` (clouds ``(B, N, 3)``; training-mode forward passes, no gradient, no step), then
    return the model in eval mode. Applied to :func:`initial_model`, it gives the untrained
    network as a batch-normalised network is used: normalised with the statistics of the data,
    which is what a training step's forward pass sees (batch statistics), not the initial
    running averages (0 and 1: batch norm as an identity)."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in bns]
    model.train()
    try:
        for k, clouds in enumerate(batches):
            for m in bns:
                m.momentum = 1.0 / (k + 1)          # the running average of k + 1 batches
            model(clouds)
    finally:
        for m, mom in zip(bns, saved):
            m.momentum = mom
    return model.eval()


def load_checkpoint(path: str | os.PathLike, card: Card | None = None, *,
                    map_location: Any = "cpu") -> tuple[torch.nn.Module, dict]:
    """The model of a checkpoint (eval mode) and the checkpoint's payload.

    ``path``: a checkpoint file, or a run folder / its ``checkpoints`` folder (newest readable
    checkpoint). With ``card``, a checkpoint whose model section differs is refused; without, the
    model is built from the card stored in the checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
        found = latest_checkpoint(folder, map_location, set_aside=False)
        if found is None:
            raise CheckpointError(f"no readable checkpoint in {folder}")
        path, state = found
    else:
        state = read_checkpoint(path, map_location)
    if card is not None:
        want = model_hash(card.data)
        if state.get("model_hash") != want:
            raise CheckpointError(
                f"{path} was trained with another model configuration than method card "
                f"{card.name!r} (profile {card.profile}): model hash {state.get('model_hash')} != {want}",
                hint="pass the card (profile, --set) the checkpoint was trained with, or card=None")
    model = _build_model(card if card is not None else _card_from_payload(state))
    model.load_state_dict(state["model"])
    model.to(map_location if isinstance(map_location, (str, torch.device)) else "cpu")
    model.eval()
    return model, state


