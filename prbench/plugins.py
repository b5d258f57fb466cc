"""Third-party plugins: new methods, blocks, losses, miners, datasets and tables without a fork.

A plugin package declares entry points in its own ``pyproject.toml``, one group per kind::

    [project.entry-points."prbench.losses"]
    batch_hard_triplet = "prbench_gem.losses:BatchHardTriplet"     # an object, registered by name

    [project.entry-points."prbench.methods"]
    pn_gem = "prbench_gem:METHOD_CARDS"     # a card file, a folder of cards, or a callable giving them

or one module in the ``prbench.plugins`` group whose import registers into the registries with the
usual decorators (``@LOSSES.register("...")``)::

    [project.entry-points."prbench.plugins"]
    gem = "prbench_gem.register"

Rules (the pytest/xarray pattern): entry points are discovered once per process and cached; a
registry loads its plugins right after its built-ins, so a plugin can never shadow a built-in: a
duplicate name warns and keeps the built-in; a plugin that fails to import warns with its name and
the error and is skipped; ``PRBENCH_DISABLE_PLUGINS=1`` turns discovery off; ``--plugin MODULE``
imports one module for one command. ``prbench list`` shows where each name comes from.

This module only discovers: :class:`Discovery` loads the entry points of a kind into the registry
it is handed, and :mod:`prbench.catalog` hands it each registry when that registry first loads.
"""

from __future__ import annotations

import functools
import importlib
import logging
import os
import warnings
from importlib import metadata
from typing import Callable, Iterable

from .cards import register_cards
from .errors import PrbenchError
from .registry import FAILED_PLUGINS, PluginWarning, Registry, registering_as

__all__ = ["PluginWarning", "NOT_PLUGINS", "Discovery", "entry_points", "disabled", "import_plugin_modules", "reset_cache"]

log = logging.getLogger("prbench.plugins")

#: top-level packages whose code is prbench's or the platform's, never a plugin's: left out of a
#: run identity's plugin code (prbench.provenance) and of the frames an error names as plugin code
#: (prbench.contracts; the standard library is told by its path)
NOT_PLUGINS = frozenset({"prbench", "torch", "builtins", "numpy", "functools"})

GROUP_PREFIX = "prbench."
MODULES_GROUP = "prbench.plugins"
CARD_KINDS = ("methods", "datasets", "tables")


def disabled() -> bool:
    return os.environ.get("PRBENCH_DISABLE_PLUGINS", "").strip().lower() in ("1", "true", "yes", "on")


@functools.lru_cache(maxsize=None)
def entry_points(group: str) -> tuple[metadata.EntryPoint, ...]:
    """Entry points of ``group``, discovered once per process."""
    return tuple(metadata.entry_points(group=group))


def reset_cache() -> None:
    """Forget discovered entry points (tests)."""
    entry_points.cache_clear()


def _describe(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    name = getattr(dist, "name", None) if dist is not None else None
    return f"plugin {ep.name!r}" + (f" from {name}" if name else "") + f" ({ep.value})"


def _warn(msg: str) -> None:
    """Once: a PluginWarning, which the command line shows through its log (prbench.cli)."""
    warnings.warn(msg, PluginWarning, stacklevel=3)


def _failed(source: str, e: Exception) -> None:
    FAILED_PLUGINS[source] = f"{type(e).__name__}: {e}"
    _warn(f"{source} failed to load and is skipped: {type(e).__name__}: {e}")


def _load_kind_entry(registry: Registry, kind: str, ep: metadata.EntryPoint) -> None:
    source = _describe(ep)
    try:
        obj = ep.load()
    except Exception as e:  # noqa: BLE001 - a broken plugin must not break prbench
        _failed(source, e)
        return
    with registering_as(source):
        try:
            if kind in CARD_KINDS:
                register_cards(registry, obj, source, warn=_warn)
            else:
                registry.register(ep.name, obj, source=source)
        except PrbenchError as e:
            _warn(f"{source} is skipped: {e.message}")


def _import_module(module: str, source: str, strict: bool) -> None:
    with registering_as(source):
        try:
            importlib.import_module(module)
        except Exception as e:  # noqa: BLE001
            if strict:
                raise PrbenchError(f"{source}: cannot import {module}: {type(e).__name__}: {e}",
                                   hint="check the module path and that its package is installed") from e
            _failed(source, e)


class Discovery:
    """The plugins of one catalog: ``load(registry, kind)`` registers the entry points of the group
    ``prbench.<kind>`` into ``registry`` and, the first time it is called, imports the modules of
    the ``prbench.plugins`` group (whose imports register into whichever registries they use).

    ``entry_points``: group -> entry points (default: the installed distributions', cached); a test
    hands in its own table instead of installing anything.
    """

    def __init__(self, entry_points: Callable[[str], Iterable[metadata.EntryPoint]] = entry_points):
        self.entry_points = entry_points
        self.modules_loaded = False

    def load(self, registry: Registry, kind: str) -> None:
        if disabled():
            return
        for ep in self.entry_points(GROUP_PREFIX + kind):
            _load_kind_entry(registry, kind, ep)
        if not self.modules_loaded:
            self.modules_loaded = True
            for ep in self.entry_points(MODULES_GROUP):
                _import_module(ep.value.split(":")[0], _describe(ep), strict=False)


def import_plugin_modules(modules: Iterable[str]) -> None:
    """Import each module named with ``--plugin``; its import registers what it provides."""
    for mod in modules:
        _import_module(mod, f"--plugin {mod}", strict=True)
