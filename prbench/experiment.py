"""An experiment, resolved once: a method card with its ``--set`` overrides, a protocol, a profile
and a seed (or a weights file to evaluate), its card loaded and checked, its training recipe read
(:class:`prbench.train.Recipe`), and its loss and miner resolved to the calls they make
(:class:`prbench.specs.CallSpec`). The command line builds it with
:func:`experiment`; the runner, the launchers' jobs and the engine take it as it is, so nothing
below re-reads YAML or ``--set`` text (``tests/test_resolved_once.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable

from .cards import Card
from .catalog import load_card
from .specs import CallSpec

if TYPE_CHECKING:
    from .store import RunFolder
    from .train.recipe import Recipe

__all__ = ["Experiment", "Planned", "experiment", "default_profile"]

# The profiles (their names, the synthetic tree and the CPU threads of each) are the catalog's,
# read from methods/_profiles.yaml: prbench.catalog.profile(name), profile_names().


def default_profile(device: str | None = "auto") -> tuple[str, str]:
    """``paper`` where CUDA is present, ``cpu`` otherwise, and why."""
    import torch

    if device not in (None, "auto") and not str(device).startswith("cuda"):
        return "cpu", f"--device {device} is not a GPU"
    if torch.cuda.is_available():
        return "paper", f"a CUDA device is present ({torch.cuda.get_device_name(0)})"
    return "cpu", "no CUDA device is present (the paper profile would take days on a CPU)"


@dataclass(frozen=True)
class Experiment:
    method: str                       # canonical method name
    protocol: str                     # baseline | refine
    profile: str
    overrides: tuple[str, ...] = ()
    seed: int = 0
    weights: str | None = None        # a weights file to evaluate (no training), its SHA-256 and widths
    weights_sha256: str = ""
    widths: tuple[str, ...] = ()
    weights_source: str = ""          # where the weights came from (Weights.describe_source)
    # resolved once by experiment(): the card (profile, overrides, widths applied), its training
    # recipe, and the loss and miner it trains with, checked against their signatures (not part
    # of equality: derived)
    resolved: Card | None = field(default=None, compare=False, repr=False)
    loss: CallSpec | None = field(default=None, compare=False, repr=False)
    miner: Any = field(default=None, compare=False, repr=False)
    recipe: Recipe | None = field(default=None, compare=False, repr=False)

    def card(self) -> Card:
        """The resolved card (resolved on first use for an Experiment made without experiment())."""
        if self.resolved is None:
            object.__setattr__(self, "resolved", load_card("methods", self.method, profile=self.profile,
                                                           overrides=[*self.overrides, *self.widths]))
        return self.resolved

    def training_recipe(self) -> Recipe:
        """The card's training recipe, checked (read on first use for an Experiment made without
        experiment())."""
        if self.recipe is None:
            from .train.recipe import Recipe

            object.__setattr__(self, "recipe", Recipe.from_card(self.card()))
        return self.recipe

    def describe(self) -> str:
        extra = f" [{', '.join(self.overrides)}]" if self.overrides else ""
        if self.weights:
            return f"{self.method}{extra} weights {self.weights_sha256[:12]} {self.protocol}/{self.profile}"
        return f"{self.method}{extra} {self.protocol}/{self.profile} seed {self.seed}"


@dataclass
class Planned:
    """What running an experiment would do (:meth:`prbench.runner.Runner.plan`): reuse a stored run,
    resume one or train it, with the estimates of :mod:`prbench.estimates`."""

    experiment: Experiment
    card: Card
    identity: dict
    run: RunFolder | None        # the existing run, if any
    state: str             # "reuse" | "resume" | "train"
    estimate_s: float | None = None
    continues: tuple[str, int] | None = None   # "resume" from a shorter run: (its run id, the step)
    evaluate_s: float | None = None            # --dry-run: seconds to embed what is not evaluated yet

    @property
    def action(self) -> str:
        if self.continues and self.state == "resume":
            return f"resume from {self.continues[0]} (step {self.continues[1]:,})"
        return self.state


def experiment(method: str, protocol: str, profile: str, overrides: Iterable[str] = (), *,
               loss: str | None = None, seed: int = 0, weights: str | None = None) -> Experiment:
    """An experiment with every name resolved and the card checked (a typo fails here).

    ``weights``: a prbench weights file to evaluate instead of training (its widths apply to the
    card; the seed and the loss then play no part)."""
    from .data.sources import protocol as get_protocol
    from .catalog import LOSSES, METHODS

    method = METHODS.canonical(method)
    proto = get_protocol(protocol)["name"]
    ovs = list(overrides)
    if loss is not None:
        ovs.append(f"loss.name={LOSSES.canonical(loss)}")
    extra: dict = {}
    if weights is not None:
        extra = _weights_fields(method, weights, profile)
        seed = 0
    from .train import Recipe, check_card, loss_spec, miner_spec

    card = load_card("methods", method, profile=profile, overrides=[*ovs, *extra.get("widths", ())])
    # the recipe, the loss and the miner resolved once (unknown keys, wrong types, an unknown
    # loss fail now), then carried as values: the engine builds them as they are
    recipe = Recipe.from_card(card)
    spec, miner = loss_spec(card), miner_spec(card, recipe)
    if weights is None:
        check_card(card, spec, miner, recipe)   # every loss and miner value in range, before any data
    _check_model(card)
    return Experiment(method, proto, profile, tuple(ovs), int(seed), **extra, resolved=card, loss=spec, miner=miner,
                      recipe=recipe)


def _weights_fields(method: str, path: str, profile: str) -> dict:
    """The Experiment fields of a weights file: its absolute path, SHA-256 and widths, after
    checking that it is of ``method``'s network and fits it at ``profile``."""
    import json

    from .models import build_model
    from .weights import read_weights

    w = read_weights(path)
    build_model(method, profile, weights=w)       # refuses another network or shapes that do not fit
    return {"weights": str(Path(path).resolve()), "weights_sha256": w.sha256,
            "widths": tuple(f"model.{k}={json.dumps(v)}" for k, v in w.widths.items()),
            "weights_source": w.describe_source()}


def _check_model(card: Card) -> None:
    """Build the card's model on the meta device (no memory, no initialisation): an unknown block,
    a block parameter it does not take or a model class that cannot be imported fails before any
    data is read; then the network's contract on two random clouds (:func:`prbench.contracts.check_network`)."""
    from .contracts import check_network
    from .models import count_parameters

    count_parameters(card)
    check_network(card)
