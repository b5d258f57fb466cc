"""The catalog: prbench's registries, and the one place that fills them.

:class:`Catalog` holds one :class:`~prbench.registry.Registry` per kind (methods, blocks, losses,
miners, datasets, tables, profiles) and wires each to what fills it, lazily, on its first lookup:

* card kinds (methods, datasets, tables): the ``*.yaml`` of the card folders
  (:func:`prbench.paths.card_dirs`: ``--cards``, ``PRBENCH_CARDS``, the checkout, the wheel; the
  first folder that has a name wins), then the plugins' card entry points;
* code kinds (blocks, losses, miners): the modules whose import registers them (``prbench.nn``,
  ``prbench.losses``, ``prbench.mining``), then the plugins' entry points;
* profiles: the first ``methods/_profiles.yaml`` of the card folders (not extended by plugins).

The first registry that loads also imports the ``prbench.plugins`` modules (:mod:`prbench.plugins`).
:func:`load_card` resolves a card by name with the profiles that apply to it.

The process's catalog is :data:`CATALOG`; its registries are the module's ``METHODS``, ``BLOCKS``,
``LOSSES``, ``MINERS``, ``DATASETS``, ``TABLES`` and ``PROFILES``. A test builds a
``Catalog(builtins=..., entry_points=...)`` of its own instead of patching these.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable, Mapping, Union

from .cards import Card, CardRef, Profile, read_profiles, register_cards, resolve_card
from .errors import CardError, UnknownNameError
from .paths import card_dirs
from .plugins import Discovery
from .registry import Registry

__all__ = [
    "Catalog", "CATALOG", "METHODS", "BLOCKS", "LOSSES", "MINERS", "DATASETS", "TABLES", "PROFILES", "PERTURBATIONS",
    "get_registry", "load_card", "rescan_cards", "profile", "profile_list", "profile_names",
    "card_folders", "profiles_file", "PRBENCH_BUILTINS",
]

#: what fills a registry before its plugins: modules to import, or a function that registers
Builtins = Union[Iterable[str], Callable[[Registry], None]]

CARD_KINDS = ("methods", "datasets", "tables")
#: registry key -> (the registry's kind, in messages; the hint of an unknown name)
KINDS: dict[str, tuple[str, str | None]] = {
    "methods": ("method", "add a method with a card in methods/ (or a plugin, docs/plugins.md)"),
    "blocks": ("block", None),
    "losses": ("loss", None),
    "miners": ("miner", None),
    "datasets": ("dataset", "add a dataset with a card in datasets/ (or a plugin, docs/plugins.md)"),
    "tables": ("table", "add a table with a spec in results/specs/ (or a plugin, docs/plugins.md)"),
    "profiles": ("profile", "add a profile to methods/_profiles.yaml"),
    "perturbations": ("perturbation", None),
}
#: kinds whose plugins come from entry points (profiles come from the card folders only)
PLUGIN_KINDS = ("methods", "blocks", "losses", "miners", "datasets", "tables", "perturbations")


def card_folders(kind: str) -> Callable[[Registry], None]:
    """Built-ins of a card kind: every card of the kind's card folders, in search order."""

    def load(reg: Registry) -> None:
        for folder in card_dirs(kind):
            register_cards(reg, folder, source=str(folder), first_wins=True)

    return load


def profiles_file() -> Path | None:
    """The ``_profiles.yaml`` of the method cards: the first one of the card folders."""
    for folder in card_dirs("methods"):
        if (folder / "_profiles.yaml").is_file():
            return folder / "_profiles.yaml"
    return None


def _load_profiles(reg: Registry) -> None:
    path = profiles_file()
    if path is not None:
        for i, p in enumerate(read_profiles(path).values()):
            reg.register(p.name, p, meta={"summary": p.summary, "order": i})


#: prbench's own built-ins, kind by kind
PRBENCH_BUILTINS: dict[str, Builtins] = {
    "methods": card_folders("methods"),
    "blocks": ["prbench.nn"],
    "losses": ["prbench.losses"],
    "miners": ["prbench.mining"],
    "datasets": card_folders("datasets"),
    "tables": card_folders("tables"),
    "profiles": _load_profiles,
    "perturbations": ["prbench.data.perturb"],
}


class Catalog:
    """One registry per kind, each filled on first lookup by its built-ins, then its plugins.

    ``builtins``: kind -> modules to import or a function that registers (default: prbench's own,
    :data:`PRBENCH_BUILTINS`); a kind that a given mapping leaves out starts empty. A code kind's
    built-in modules register into :data:`CATALOG` when they are imported (their decorators name
    its registries), so a catalog of one's own gets code built-ins through functions.
    ``entry_points``: group -> entry points (default: the installed plugins'), see
    :class:`prbench.plugins.Discovery`.
    """

    def __init__(self, builtins: Mapping[str, Builtins] | None = None, *,
                 entry_points: Callable[[str], Iterable] | None = None):
        given = PRBENCH_BUILTINS if builtins is None else builtins
        unknown = set(given) - set(KINDS)
        if unknown:
            raise UnknownNameError("registry", sorted(unknown)[0], KINDS)
        self.discovery = Discovery() if entry_points is None else Discovery(entry_points)
        #: registry key ('methods', 'losses', ...) -> registry; each is also an attribute
        #: (``catalog.methods``, ``catalog.losses``, ...)
        self.registries: dict[str, Registry] = {}
        for key, (kind, hint) in KINDS.items():
            plugins = (lambda reg, key=key: self.discovery.load(reg, key)) if key in PLUGIN_KINDS else None
            self.registries[key] = Registry(kind, builtins=given.get(key, ()), plugins=plugins, hint=hint)
            setattr(self, key, self.registries[key])

    def _key(self, kind: str) -> str:
        key = kind if kind in self.registries else kind + "s"
        if key not in self.registries:
            raise UnknownNameError("registry", kind, self.registries)
        return key

    def registry(self, kind: str) -> Registry:
        """The registry of ``kind`` ('methods' or 'method', ...)."""
        return self.registries[self._key(kind)]

    def rescan_cards(self) -> None:
        """Forget the registered cards (methods, datasets, tables) and the profiles, so that the
        next lookup scans the card folders again: after ``--cards`` adds or removes a folder
        within one process."""
        for key in (*CARD_KINDS, "profiles"):
            self.registries[key].reset()

    # -- profiles -----------------------------------------------------------------------------
    def profile_list(self) -> list[Profile]:
        """The profiles of the method cards, in the order of their file."""
        return [e.obj for e in sorted(self.registries["profiles"].entries(), key=lambda e: e.meta.get("order", 0))]

    def profile_names(self, kind: str = "methods") -> list[str]:
        """Profiles defined for a card kind (from the first ``_profiles.yaml`` found)."""
        key = self._key(kind)
        if key == "methods":
            return [p.name for p in self.profile_list()]
        for folder in card_dirs(key):
            if (folder / "_profiles.yaml").is_file():
                return list(read_profiles(folder / "_profiles.yaml"))
        return []

    def profile(self, name: str) -> Profile:
        """A profile of the method cards by its exact name (it is part of the run identity)."""
        names = self.profile_names()
        if name not in names:
            raise UnknownNameError("profile", name, names)
        return self.registries["profiles"].get(name)

    def _kind_profiles(self, key: str, card: Path) -> dict[str, Profile]:
        """The kind-wide profiles for the card file ``card``: the ``_profiles.yaml`` beside it,
        else the first one of the kind's card folders (so a plugin's cards follow prbench's)."""
        own = card.parent / "_profiles.yaml"
        if key == "methods":
            reg = self.registries["profiles"]
            main = {e.name: e.obj for e in reg.entries()}
            if not own.is_file() or any(p.path == own for p in main.values()):
                return main
            return read_profiles(own)
        if own.is_file():
            return read_profiles(own)
        for folder in card_dirs(key if key in CARD_KINDS else "methods"):
            if (folder / "_profiles.yaml").is_file():
                return read_profiles(folder / "_profiles.yaml")
        return {}

    # -- cards --------------------------------------------------------------------------------
    def load_card(self, kind: str, name: str, *, profile: str | None = None,
                  overrides: Iterable[str] = ()) -> Card:
        """Resolve a card by registry name: base chain, profile, then ``--set`` overrides."""
        key = self._key(kind)
        reg = self.registries[key]
        entry = reg.entry(name)
        ref = entry.obj
        if not isinstance(ref, CardRef):
            raise CardError(f"{reg.kind} {entry.name!r} is not a card (it comes from {entry.source})")
        profiles = self._kind_profiles(key, ref.path) if profile is not None else None
        return resolve_card(reg.kind, entry.name, entry.aliases, ref.path, profile=profile,
                            profiles=profiles, overrides=overrides,
                            call_keys=self._call_keys if key == "methods" else None)

    #: the sections of a method card that name a registered call, and its registry
    CALL_SECTIONS = {("loss",): "losses", ("train", "mining"): "miners"}

    def _call_keys(self, path: tuple[str, ...], section: dict) -> list[str]:
        """The parameters the call a method card's section names takes (``--set loss.scale=2``
        for a plugin loss that has ``scale``), none for another section or an unknown name."""
        from .specs import keyword_parameters

        registry = self.CALL_SECTIONS.get(tuple(path))
        name = section.get("name")
        if registry is None or not isinstance(name, str):
            return []
        try:
            target = self.registries[registry].get(name)
        except UnknownNameError:
            return []
        return [k for k in keyword_parameters(target, named=True) or [] if k != "name"]


#: the process's catalog
CATALOG = Catalog()

METHODS = CATALOG.registries["methods"]
BLOCKS = CATALOG.registries["blocks"]
LOSSES = CATALOG.registries["losses"]
PERTURBATIONS = CATALOG.registries["perturbations"]
MINERS = CATALOG.registries["miners"]
DATASETS = CATALOG.registries["datasets"]
TABLES = CATALOG.registries["tables"]
PROFILES = CATALOG.registries["profiles"]

get_registry = CATALOG.registry
load_card = CATALOG.load_card
rescan_cards = CATALOG.rescan_cards
profile = CATALOG.profile
profile_list = CATALOG.profile_list
profile_names = CATALOG.profile_names
