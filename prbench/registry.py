"""Named registries, and the context in which a plugin registers (the mmengine pattern).

One :class:`Registry` per kind. ``register`` works as a decorator and as a call, takes aliases,
and refuses a duplicate name, saying where the first one came from. Names are matched
case-insensitively with ``-`` and ``_`` treated alike, so ``SOE-Net``, ``soe_net`` and ``soe-net``
are one name. A registry loads its built-ins lazily on first lookup (a list of modules to import,
or a function that registers them), then its plugins (a function it is given), so ``import
prbench`` and ``prbench --help`` stay light (no torch import). An unknown name raises
:class:`~prbench.errors.UnknownNameError` with the valid choices and a close match.

This module knows only registries: which registries prbench has and what fills them (the card
folders, the built-in modules, the plugins' entry points) is :mod:`prbench.catalog`.
"""

from __future__ import annotations

import contextlib
import contextvars
import fnmatch
import importlib
import re
import sys
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

from ._moved import module_getattr
from .errors import PrbenchError, UnknownNameError

__all__ = [
    "Registry", "Entry", "RegistryError", "PluginWarning", "registering_as", "current_plugin",
    "natural_key",
]

# names moved to prbench.catalog: resolved for this release with a warning (prbench/_moved.py)
__getattr__ = module_getattr(__name__)


class RegistryError(PrbenchError):
    """A registration that cannot be accepted (duplicate name or alias)."""


def normalise(name: str) -> str:
    return str(name).strip().lower().replace("-", "_")


def natural_key(s: str) -> list:
    """Sort key that orders 'run2' before 'run10'."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


class PluginWarning(UserWarning):
    """A plugin that could not be loaded, or a name it could not take."""


#: the plugins that failed to load in this process (their description -> the error), filled by
#: :mod:`prbench.plugins`: an unknown name says that it may be theirs
FAILED_PLUGINS: dict[str, str] = {}


# -- the plugin being loaded ------------------------------------------------------------------------

_current: contextvars.ContextVar[str | None] = contextvars.ContextVar("prbench_plugin", default=None)


def current_plugin() -> str | None:
    """The plugin being loaded right now (registrations made under it are plugin registrations)."""
    return _current.get()


@contextlib.contextmanager
def registering_as(source: str) -> Iterator[None]:
    """Registrations made inside come from the plugin ``source``: they load the registry's
    built-ins first (so a plugin never shadows one), a taken name warns instead of failing, and
    ``source`` is where ``prbench list`` says they come from."""
    token = _current.set(source)
    try:
        yield
    finally:
        _current.reset(token)


@dataclass
class Entry:
    name: str
    obj: Any
    aliases: tuple[str, ...] = ()
    source: str = "built-in"
    meta: dict = field(default_factory=dict)


def _describe_origin(obj: Any) -> str:
    mod = getattr(obj, "__module__", None)
    qual = getattr(obj, "__qualname__", None)
    if mod and qual:
        return f"{mod}.{qual}"
    if type(obj).__str__ is not object.__str__:   # an object that says what it is (a card: its file)
        return str(obj)
    return repr(obj)


class Registry:
    """A named collection of objects of one kind."""

    def __init__(self, kind: str, *, builtins: Iterable[str] | Callable[["Registry"], None] = (),
                 plugins: Callable[["Registry"], None] | None = None, hint: str | None = None):
        """``builtins``: modules whose import registers the built-ins, or a function that registers
        them; ``plugins``: a function that registers the plugins, called right after the built-ins."""
        self.kind = kind
        self._builtins = builtins
        self._plugins = plugins
        self._entries: dict[str, Entry] = {}
        self._keys: dict[str, str] = {}  # normalised name or alias -> canonical name
        self._loading = False
        self._loaded = False
        self.hint = hint or (f"add your own {kind} with a plugin (docs/plugins.md)")

    # -- registration -------------------------------------------------------------------------
    def register(self, name: str | Any = None, obj: Any = None, *, aliases: Iterable[str] = (),
                 source: str | None = None, meta: dict | None = None) -> Any:
        """Register ``obj`` under ``name`` (default: its ``__name__``); usable as a decorator::

            @LOSSES.register("hphn_quadruplet", aliases=["hphn"])
            class HPHNQuadrupletLoss: ...
        """
        if name is not None and not isinstance(name, str) and obj is None:
            # used as a bare decorator: @REG.register
            return self.register(None, name, aliases=aliases, source=source, meta=meta)
        if obj is None:
            def decorator(o: Any) -> Any:
                self.register(name, o, aliases=aliases, source=source, meta=meta)
                return o
            return decorator
        canonical = str(name) if name is not None else getattr(obj, "__name__", None)
        if not canonical:
            raise RegistryError(f"cannot register {obj!r} in {self.kind}: no name given")
        plugin = current_plugin()
        if plugin is not None and str(getattr(obj, "__module__", "")).startswith("prbench."):
            plugin = None  # a built-in module imported by a plugin registers as a built-in
        if plugin is not None and not self._loading:
            # a plugin registers after the built-ins are in, so it can never shadow one
            self._ensure_loaded()
            source = source or plugin
        aliases = tuple(a for a in aliases if normalise(a) != normalise(canonical))
        for key in (canonical, *aliases):
            k = normalise(key)
            if k in self._keys:
                first = self._entries[self._keys[k]]
                if first.obj is obj and first.name == canonical:
                    return obj          # the same object by a second route (a decorator and an entry point)
                if plugin is not None and not self._loading:
                    warnings.warn(f"{plugin}: {self.kind} {key!r} is already registered (from "
                                  f"{first.source}); keeping it and ignoring the plugin's",
                                  PluginWarning, stacklevel=2)
                    return obj
                raise RegistryError(
                    f"{self.kind} {key!r} is already registered as {first.name!r} "
                    f"(from {first.source}: {_describe_origin(first.obj)}); "
                    f"refusing {_describe_origin(obj)}",
                    hint="choose another name, or remove the duplicate")
        if source is None:
            source = "built-in" if self._loading else _caller_module()
        entry = Entry(canonical, obj, aliases, source, dict(meta or {}))
        self._entries[canonical] = entry
        for key in (canonical, *aliases):
            self._keys[normalise(key)] = canonical
        return obj

    def unregister(self, name: str) -> None:
        entry = self.entry(name)
        del self._entries[entry.name]
        for k in [k for k, v in self._keys.items() if v == entry.name]:
            del self._keys[k]

    # -- lazy built-ins ----------------------------------------------------------------------
    def _ensure_loaded(self) -> None:
        if self._loaded or self._loading:
            return
        self._loading = True
        try:
            if callable(self._builtins):
                self._builtins(self)
            else:
                for module in self._builtins:
                    importlib.import_module(module)
        finally:
            self._loading = False
        self._loaded = True  # before plugins, which may register into this registry
        if self._plugins is not None:
            self._plugins(self)

    def reset(self) -> None:
        """Forget what was loaded (the built-ins, the plugins and whatever registered since), so
        that the next lookup loads them again: card folders added or removed within one process.
        A registry that has not loaded yet is left as it is."""
        if not self._loaded:
            return
        self._entries.clear()
        self._keys.clear()
        self._loaded = False

    # -- lookup -------------------------------------------------------------------------------
    def canonical(self, name: str) -> str:
        """The registered name for ``name`` or one of its aliases."""
        self._ensure_loaded()
        key = normalise(name)
        if key in self._keys:
            return self._keys[key]
        hint = self.hint
        if FAILED_PLUGINS:
            hint = ("it may come from a plugin that failed to load: " +
                    "; ".join(f"{who}: {why}" for who, why in FAILED_PLUGINS.items()) +
                    " (fix it, or run with --plugin MODULE to see its import error)")
        raise UnknownNameError(self.kind, name, self._entries.keys(), hint=hint)

    def entry(self, name: str) -> Entry:
        return self._entries[self.canonical(name)]

    def get(self, name: str) -> Any:
        return self.entry(name).obj

    def __contains__(self, name: object) -> bool:
        self._ensure_loaded()
        return isinstance(name, str) and normalise(name) in self._keys

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def __len__(self) -> int:
        self._ensure_loaded()
        return len(self._entries)

    def names(self, pattern: str | Iterable[str] | None = None) -> list[str]:
        """Registered names matching the glob ``pattern`` (or any of several), naturally sorted.

        Aliases match too, and select their canonical name.
        """
        self._ensure_loaded()
        if pattern is None:
            found = set(self._entries)
        else:
            pats = [pattern] if isinstance(pattern, str) else list(pattern)
            found = set()
            for p in pats:
                pn = normalise(p)
                found.update(v for k, v in self._keys.items() if fnmatch.fnmatchcase(k, pn))
        return sorted(found, key=natural_key)

    def entries(self, pattern: str | Iterable[str] | None = None) -> list[Entry]:
        return [self._entries[n] for n in self.names(pattern)]

    def resolve_list(self, names: str | Iterable[str]) -> list[str]:
        """Canonical names for a comma-separated string or a list; every name checked first."""
        if isinstance(names, str):
            names = [n for n in names.split(",") if n.strip()]
        out: list[str] = []
        for n in names:
            c = self.canonical(n.strip())
            if c not in out:
                out.append(c)
        return out

    # -- building -----------------------------------------------------------------------------
    def build(self, cfg: Any, **kwargs: Any) -> Any:
        """Build from a name, a ``{"name": ..., **params}`` mapping, or a class/callable.

        ``None`` values are dropped first, so an unset option never clobbers a default.
        """
        if isinstance(cfg, dict):
            params = dict(cfg)
            if "name" not in params:
                raise PrbenchError(f"cannot build a {self.kind} from {cfg!r}: it has no 'name'")
            target: Any = params.pop("name")
            params.update(kwargs)
        else:
            target, params = cfg, dict(kwargs)
        params = {k: v for k, v in params.items() if v is not None}
        if isinstance(target, str):
            target = self.get(target)
        if not callable(target):
            raise PrbenchError(f"{self.kind} {cfg!r} is not callable and cannot be built")
        return target(**params)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {len(self._entries)} entries)"


def _caller_module() -> str:
    # frames walked by hand: inspect.stack() reads every frame's source lines (0.73 s of a process
    # that imports the models, losses, miners and plugins from a deep stack)
    frame = sys._getframe(2)
    for _ in range(4):
        if frame is None:
            break
        mod = frame.f_globals.get("__name__", "")
        if mod and not mod.startswith("prbench.registry"):
            return mod
        frame = frame.f_back
    return "unknown"
