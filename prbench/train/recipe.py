"""A method card's training recipe, checked (:class:`Recipe`, :func:`check_card`), and the
schedules it sets: the learning rate per epoch and the batch-norm decay per step, as the TF code
computes them (design notes: docs/training.md)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any, Callable

import torch

from ..cards import Card
from ..errors import CardError
from ..atomic import stable_hash
from ..losses import build_loss
from ..mining import build_miner
from ..catalog import LOSSES, MINERS
from ..specs import CallSpec, overridden_keys, resolve_call
from .optim import OPTIMIZERS



# -- the recipe ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Recipe:
    """The training section of a resolved method card, checked."""

    queries_per_batch: int
    positives: int
    negatives: int
    epochs: int
    optimizer: str
    lr: float
    lr_every: int
    lr_factor: float
    lr_floor: float
    bn_init: float
    bn_rate: float
    bn_step: int
    bn_clip: float
    rotation: bool
    mining: dict
    accumulate: int = 1
    max_queries_per_epoch: int = 0
    validation_every: int = 0
    validation_batches: int = 5
    num_points: int = 4096
    eval_batch_size: int = 16
    bn_unscheduled: float | None = None

    @property
    def clouds_per_tuple(self) -> int:
        return 1 + self.positives + self.negatives + 1

    @classmethod
    def from_card(cls, card: Card) -> "Recipe":
        where = f"method card {card.name!r} ({card.path})"

        def get(key: str, kind: type | tuple, default: Any = ..., low: float | None = None,
                above: float | None = None, high: float | None = None) -> Any:
            v = card.get(key, default)
            if v is ...:
                raise CardError(f"{where} has no {key}", hint="add it to the card or to methods/_base.yaml")
            kinds = kind if isinstance(kind, tuple) else (kind,)
            if not isinstance(v, kinds) or (isinstance(v, bool) and bool not in kinds):
                names = " or ".join(k.__name__ for k in kinds)
                raise CardError(f"{where}: {key} must be {names}, got {v!r}")
            if low is not None and v < low:
                raise CardError(f"{where}: {key} must be at least {low}, got {v!r}")
            if above is not None and not v > above:
                raise CardError(f"{where}: {key} must be greater than {above}, got {v!r}")
            if high is not None and v > high:
                raise CardError(f"{where}: {key} must be at most {high}, got {v!r}")
            return v

        num = (int, float)
        other = get("train.other_negative", (int, bool), 1)
        if int(other) != 1:
            raise CardError(f"{where}: train.other_negative must be 1 (each tuple has one other "
                            f"negative n*, as in the official code), got {other!r}")
        optimizer = str(get("train.optimizer", str, "tf_adam")).lower()
        if optimizer not in OPTIMIZERS:
            raise CardError(f"{where}: train.optimizer must be one of {', '.join(OPTIMIZERS)}, got {optimizer!r}",
                            hint="tf_adam is the authors' tf.train.AdamOptimizer, torch_adam torch.optim.Adam "
                                 "(docs/training.md, \"The optimiser\")")
        mining = get("train.mining", dict)
        if "name" not in mining:
            raise CardError(f"{where}: train.mining has no name", hint="latent_knn or none")
        r = cls(
            queries_per_batch=get("train.queries_per_batch", int, low=1),
            positives=get("train.positives", int, low=1),
            negatives=get("train.negatives", int, low=1),
            epochs=get("train.epochs", int, low=1),
            optimizer=optimizer,
            lr=float(get("train.lr", num, above=0)),
            lr_every=get("train.lr_decay.every", int, low=1),
            lr_factor=float(get("train.lr_decay.factor", num, above=0)),
            lr_floor=float(get("train.lr_decay.floor", num, low=0)),
            bn_init=float(get("train.bn_decay.init", num, low=0, high=1)),
            bn_rate=float(get("train.bn_decay.rate", num, above=0)),
            bn_step=get("train.bn_decay.step", int, low=1),
            bn_clip=float(get("train.bn_decay.clip", num, low=0, high=1)),
            rotation=bool(get("train.rotation", bool, False)),
            mining=dict(mining),
            accumulate=get("train.accumulate", int, 1, low=1),
            max_queries_per_epoch=get("train.max_queries_per_epoch", int, 0, low=0),
            validation_every=get("train.validation.every", int, 0, low=0),
            validation_batches=get("train.validation.batches", int, 5, low=0),
            num_points=get("model.num_points", int, 4096, low=1),
            eval_batch_size=get("eval.batch_size", int, 16, low=1),
            bn_unscheduled=_optional_fraction(card.get("train.bn_decay.unscheduled"), where),
        )
        clouds = r.queries_per_batch * r.clouds_per_tuple
        if r.accumulate > clouds:
            raise CardError(f"{where}: train.accumulate ({r.accumulate}) exceeds the clouds per step ({clouds})")
        return r


def loss_spec(card: Card) -> CallSpec:
    """The loss of a card's ``loss:`` section, checked against the loss's signature: a parameter
    set by ``--set`` that this loss does not take is an error; one the card's base chain carries
    for another loss (the base's β under HPHN) is left out (:func:`prbench.specs.resolve_call`)."""
    section = card.get("loss")
    if isinstance(section, str):
        section = {"name": section}
    if not isinstance(section, dict) or "name" not in section:
        raise CardError(f"method card {card.name!r} ({card.path}) has no loss.name")
    return resolve_call(LOSSES, "loss", section, explicit=overridden_keys(card.overrides, "loss"),
                        where=f"method card {card.name!r}", key="loss")


def miner_spec(card: Card, recipe: Recipe | None = None) -> CallSpec | Any:
    """The miner of a card's ``train.mining`` section, checked like :func:`loss_spec` (a miner
    object in the section's name is returned as it is); ``recipe``: the card's, if already read."""
    section = dict((recipe or Recipe.from_card(card)).mining)
    if not isinstance(section["name"], str):
        return section["name"]
    return resolve_call(MINERS, "miner", section, explicit=overridden_keys(card.overrides, "train.mining"),
                        where=f"method card {card.name!r}", key="train.mining")


def card_loss(card: Card) -> Callable:
    """The loss :func:`loss_spec` names, built."""
    spec = loss_spec(card)
    return build_loss(spec.name, **spec.kwargs)


def _given(spec: CallSpec) -> dict:
    """A resolved call's parameters as build_loss and build_miner pass them (a None is the default)."""
    return {k: v for k, v in spec.kwargs.items() if v is not None}


def build_run_loss(card: Card, loss: Any = None) -> tuple[Callable, dict]:
    """The loss a run trains with and its record (checkpoints, history.json, the run manifest):
    the card's (:func:`loss_spec`), the :class:`~prbench.specs.CallSpec` it was resolved to once
    (:func:`prbench.experiment.experiment`: built as it is, not resolved again), or the name or
    callable given to ``train(loss=...)`` instead."""
    if loss is None or isinstance(loss, CallSpec):
        spec = loss if loss is not None else loss_spec(card)
        fn, record = LOSSES.build(spec.name, **_given(spec)), spec.record()
    elif isinstance(loss, str):
        fn = build_loss(loss)
        record = {"name": LOSSES.canonical(loss), "params": {}, "given": "train(loss=...)"}
    else:
        fn = build_loss(loss)
        target = loss if hasattr(loss, "__qualname__") else type(loss)
        record = {"name": None, "callable": f"{target.__module__}.{target.__qualname__}",
                  "given": "train(loss=...)"}
    record["repr"] = repr(fn)[:300]
    return fn, record


def same_loss(stored: dict | None, record: dict) -> bool:
    """Whether a checkpoint's loss record and a resumed run's agree (name, parameters, callable);
    a checkpoint of an earlier version without a record is accepted, as before."""
    if not stored:
        return True

    def key(r: dict):
        return r.get("name"), json.dumps(r.get("params", {}), sort_keys=True, default=str), r.get("callable")

    return key(stored) == key(record)


def build_card_miner(card: Card, spec: Any = None, device: Any = None) -> tuple[Any, dict]:
    """The miner :func:`miner_spec` names (or ``spec``, resolved once before), built, and its
    record (checkpoints, history.json); a miner with a ``to`` method is moved to ``device`` (the
    training device: its distances are computed there)."""
    spec = spec if spec is not None else miner_spec(card)
    if isinstance(spec, CallSpec):
        built, record = MINERS.build(spec.name, **_given(spec)), spec.record()
    else:
        built, record = build_miner(spec), {"name": None, "object": f"{type(spec).__module__}.{type(spec).__qualname__}"}
    if device is not None and callable(getattr(built, "to", None)):
        built.to(device)
    return built, record


def check_card(card: Card, loss: CallSpec | None = None, miner: Any = None, recipe: Recipe | None = None) -> Recipe:
    """Every value of a card's training recipe, loss and miner checked, without data or a model:
    what ``prbench run``/``train``/``tables`` call before any work starts. ``loss``/``miner``/
    ``recipe``: what the card was resolved to (built here, not resolved again)."""
    from ..contracts import ContractError, check_loss, origin

    recipe = recipe or Recipe.from_card(card)
    spec = loss if loss is not None else loss_spec(card)
    try:
        fn, _ = build_run_loss(card, spec)
    except TypeError as e:     # the registered object is not a factory of the loss
        raise ContractError(f"method card {card.name!r} ({card.path}): the loss {spec.name!r} "
                            f"({origin(LOSSES, spec.name)}) could not be made from the card's parameters "
                            f"{_given(spec)}: {e}",
                            hint="register a factory: a class whose instances are the loss, or a function that "
                                 "takes the loss's parameters and returns the loss (docs/plugins.md, "
                                 "section 'The contracts, checked before any data')") from e
    check_loss(card, spec.name, fn)
    build_card_miner(card, miner)
    return recipe


def _optional_fraction(v: Any, where: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) < 1.0:
        raise CardError(f"{where}: train.bn_decay.unscheduled must be null or a decay in [0, 1), got {v!r}")
    return float(v)


def learning_rate(recipe: Recipe, epoch: int) -> float:
    """``max(lr · factor^(epoch // every), floor)`` (the TF ``get_learning_rate``)."""
    return max(recipe.lr * recipe.lr_factor ** (epoch // recipe.lr_every), recipe.lr_floor)


class EpochSchedule:
    """The TF learning-rate schedule, set at the start of each epoch (see :func:`learning_rate`); the
    ``scheduler`` of a checkpoint."""

    def __init__(self, optimizer, recipe: Recipe):
        self.optimizer = optimizer
        self.recipe = recipe
        self.epoch = 0
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(self.recipe, self.epoch)

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "lr": learning_rate(self.recipe, self.epoch)}

    def load_state_dict(self, state: dict) -> None:
        self.set_epoch(state["epoch"])


def bn_decay(recipe: Recipe, step: int) -> float:
    """``min(clip, 1 − init · rate^floor(step · B_q / step_size))`` (the TF ``get_bn_decay``)."""
    exponent = (step * recipe.queries_per_batch) // recipe.bn_step
    return min(recipe.bn_clip, 1.0 - recipe.bn_init * recipe.bn_rate ** exponent)


def weights_digest(model: torch.nn.Module) -> str:
    """SHA-256 of a model's parameters and buffers (names, dtypes, shapes and bytes)."""
    h = hashlib.sha256()
    for name, t in model.state_dict().items():
        t = t.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def model_hash(card_data: dict) -> str:
    """Hash of the resolved card's model section: what a checkpoint's weights fit."""
    return stable_hash(card_data.get("model", {}), length=16)


