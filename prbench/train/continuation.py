"""A longer budget continuing a shorter run: ``train.epochs`` only says where a run stops (the
learning rate is scheduled per epoch, the batch-norm decay and the mining per step), so the
newest checkpoint of a run with fewer epochs and otherwise the same card is a checkpoint of the
longer run, once re-keyed to its card. tests/test_extend.py trains both ways and compares the
weights, the optimiser state and every epoch's loss bit for bit. It writes no step, only which
card a checkpoint belongs to."""

from __future__ import annotations

import os
from pathlib import Path

from ..atomic import stable_hash
from ..cards import Card

from .checkpoint import CheckpointError, save_checkpoint
from .recipe import model_hash


def card_hash(card_data: dict) -> str:
    """The card a checkpoint belongs to, as the engine computes it (``_Engine.card_hash``)."""
    return stable_hash(card_data, length=16)


def trajectory(card_data: dict) -> dict:
    """What fixes a run's steps up to any point: the card's model, loss and train sections
    without ``train.epochs``."""
    train = {k: v for k, v in (card_data.get("train") or {}).items() if k != "epochs"}
    return {"model": card_data.get("model"), "loss": card_data.get("loss"), "train": train}


def continue_checkpoint(state: dict, card: Card, folder: str | os.PathLike, *, source: dict) -> Path:
    """Write ``state``, a checkpoint of a run of fewer epochs than ``card`` and otherwise the same
    card, into ``folder`` as a checkpoint of ``card``'s run, so that training ``card`` continues
    from it. ``source`` (the run id, its epochs, the step) is recorded as ``continued_from``."""
    theirs, ours = state.get("card") or {}, card.data
    if stable_hash(trajectory(theirs)) != stable_hash(trajectory(ours)):
        raise CheckpointError(f"checkpoint of run {source.get('run_id')} has another card than "
                              f"{card.name!r} beyond train.epochs; it cannot be continued")
    before, after = int((theirs.get("train") or {}).get("epochs", 0)), int(ours["train"]["epochs"])
    if before >= after or int(state.get("epoch", after)) >= after:
        raise CheckpointError(f"checkpoint of run {source.get('run_id')} ({before} epochs, epoch "
                              f"{state.get('epoch')}) is not short of {card.name!r}'s {after} epochs")
    state = dict(state, card=ours, card_name=card.name, card_path=str(card.path), profile=card.profile,
                 overrides=list(card.overrides), card_hash=card_hash(ours), model_hash=model_hash(ours),
                 complete=False, continued_from=dict(source))
    Path(folder).mkdir(parents=True, exist_ok=True)
    return save_checkpoint(Path(folder) / f"step-{int(state['step']):09d}.ckpt", state)
