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
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import importlib
import logging
import os
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Iterator

from .errors import PrbenchError

log = logging.getLogger("prbench.plugins")

GROUP_PREFIX = "prbench."
MODULES_GROUP = "prbench.plugins"
CARD_KINDS = ("methods", "datasets", "tables")

_current: contextvars.ContextVar[str | None] = contextvars.ContextVar("prbench_plugin", default=None)
_modules_loaded = False


class PluginWarning(UserWarning):
    """A plugin that could not be loaded, or a name it could not take."""


def disabled() -> bool:
    return os.environ.get("PRBENCH_DISABLE_PLUGINS", "").strip().lower() in ("1", "true", "yes", "on")


@functools.lru_cache(maxsize=None)
def _entry_points(group: str) -> tuple[metadata.EntryPoint, ...]:
    """Entry points of ``group``, discovered once per process."""
    return tuple(metadata.entry_points(group=group))


def current_plugin() -> str | None:
    """The plugin being loaded right now (registrations made under it are plugin registrations)."""
    return _current.get()


@contextlib.contextmanager
def loading(source: str) -> Iterator[None]:
    token = _current.set(source)
    try:
        yield
    finally:
        _current.reset(token)


def _describe(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    name = getattr(dist, "name", None) if dist is not None else None
    return f"plugin {ep.name!r}" + (f" from {name}" if name else "") + f" ({ep.value})"


def _warn(msg: str) -> None:
    warnings.warn(msg, PluginWarning, stacklevel=3)
    log.warning(msg)


def register_cards(kind: str, paths: Any, source: str) -> list[str]:
    """Register card files (a file, a folder of ``*.yaml``, or a list of either) into ``kind``."""
    from .cards import read_card_header
    from .registry import CardRef, RegistryError, get_registry

    reg = get_registry(kind)
    if callable(paths):
        paths = paths()
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            files += sorted(f for f in p.glob("*.yaml") if not f.name.startswith("_"))
        elif p.is_file():
            files.append(p)
        else:
            raise PrbenchError(f"{source}: card path {p} does not exist")
    added = []
    for f in files:
        name, aliases, meta = read_card_header(f)
        try:
            reg.register(name, CardRef(f.resolve()), aliases=aliases, source=source, meta=meta)
            added.append(name)
        except RegistryError as e:
            _warn(f"{source}: {e.message}; keeping the existing one")
    return added


def _load_kind_entry(registry, kind: str, ep: metadata.EntryPoint) -> None:
    source = _describe(ep)
    try:
        obj = ep.load()
    except Exception as e:  # noqa: BLE001 - a broken plugin must not break prbench
        _warn(f"{source} failed to load and is skipped: {type(e).__name__}: {e}")
        return
    with loading(source):
        try:
            if kind in CARD_KINDS:
                register_cards(kind, obj, source)
            else:
                registry.register(ep.name, obj, source=source)
        except PrbenchError as e:
            _warn(f"{source} is skipped: {e.message}")


def _import_module(module: str, source: str, strict: bool) -> None:
    with loading(source):
        try:
            importlib.import_module(module)
        except Exception as e:  # noqa: BLE001
            if strict:
                raise PrbenchError(f"{source}: cannot import {module}: {type(e).__name__}: {e}",
                                   hint="check the module path and that its package is installed") from e
            _warn(f"{source} failed to import and is skipped: {type(e).__name__}: {e}")


def load_plugins(registry) -> None:
    """Called by a registry right after its built-ins: its kind's entry points, then (once) the
    ``prbench.plugins`` modules."""
    global _modules_loaded
    if disabled():
        return
    from .registry import REGISTRIES

    kind = next((k for k, r in REGISTRIES.items() if r is registry), None)
    if kind is not None:
        for ep in _entry_points(GROUP_PREFIX + kind):
            _load_kind_entry(registry, kind, ep)
    if not _modules_loaded:
        _modules_loaded = True
        for ep in _entry_points(MODULES_GROUP):
            _import_module(ep.value.split(":")[0], _describe(ep), strict=False)


def import_plugin_modules(modules: Iterable[str]) -> None:
    """Import each module named with ``--plugin``; its import registers what it provides."""
    for mod in modules:
        _import_module(mod, f"--plugin {mod}", strict=True)


def reset_cache() -> None:
    """Forget discovered entry points (tests)."""
    global _modules_loaded
    _entry_points.cache_clear()
    _modules_loaded = False
