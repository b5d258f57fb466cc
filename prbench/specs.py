"""Checked calls: a registered name and the parameters it is called with, resolved once.

A card names its loss and its miner with their parameters (``loss: {name: hphn_quadruplet,
margin: 0.5}``). :func:`resolve_call` turns such a section into a :class:`CallSpec`: the canonical
name and only the parameters the target's signature takes, checked in one place. A parameter the
user set (``--set loss.second_margin=0.3``) that the target does not take is an error; one the
card's base chain carries for another loss (the base's β under SOE-Net's HPHN) is left out of the
call and named in :attr:`CallSpec.unused`. ``tests/test_specs.py`` backs both rules.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from .errors import PrbenchError

__all__ = ["CallSpec", "keyword_parameters", "resolve_call", "overridden_keys"]


def keyword_parameters(target: Any, *, named: bool = False) -> list[str] | None:
    """The names ``target`` (a class or function) accepts as keyword arguments, or None when it
    takes ``**kwargs`` or has no inspectable signature (then any name may be passed). ``named``:
    the names it declares even when it also takes ``**kwargs``."""
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return None
    params = sig.parameters.values()
    if not named and any(p.kind is p.VAR_KEYWORD for p in params):
        return None
    return [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


@dataclass(frozen=True)
class CallSpec:
    """A registered target and its checked parameters: what is actually built and recorded."""

    kind: str                                   # "loss", "miner"
    name: str                                   # canonical registry name
    params: tuple[tuple[str, Any], ...] = ()
    unused: tuple[str, ...] = field(default=(), compare=False)   # card keys left out of the call

    @property
    def kwargs(self) -> dict[str, Any]:
        return dict(self.params)

    def record(self) -> dict[str, Any]:
        """The JSON form stored with a checkpoint: ``{"name": ..., "params": {...}}``."""
        return {"name": self.name, "params": self.kwargs}

    def describe(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params)
        return f"{self.name}({args})"


def overridden_keys(overrides: Iterable[str], section: str) -> set[str]:
    """The keys directly under ``section`` (a dotted path such as ``train.mining``) that
    ``--set`` overrides name."""
    from .cards import parse_override

    prefix = section.split(".")
    keys = set()
    for ov in overrides:
        parts, value = parse_override(ov)
        if parts == prefix and isinstance(value, Mapping):
            keys.update(str(k) for k in value)
        elif len(parts) > len(prefix) and parts[:len(prefix)] == prefix:
            keys.add(parts[len(prefix)])
    return keys


def resolve_call(registry, kind: str, section: Mapping[str, Any], *, explicit: Iterable[str] = (),
                 where: str, key: str, origin: str = "--set {key}.{param}=...") -> CallSpec:
    """``section`` (``{name, **params}``) checked against ``registry``'s target of that name.

    ``explicit``: the parameter names the user set (``--set``); one of them the target does not
    take is an error naming the ones it takes. Other untaken keys (a card base's parameters of
    another loss) are left out and listed in ``unused``. ``None`` values mean "the target's
    default" and are left out too. ``key``: the card path of the section; ``origin``: how the user
    set a parameter (a template with ``{key}`` and ``{param}``), both for messages."""
    if "name" not in section:
        raise PrbenchError(f"{where}: {key} has no name", hint=f"for example --set {key}.name=...")
    name = registry.canonical(str(section["name"]))
    accepted = keyword_parameters(registry.get(name))
    params, unused = [], []
    explicit = set(explicit)
    for k, v in section.items():
        if k == "name":
            continue
        if accepted is not None and k not in accepted:
            if k in explicit:
                how = origin.format(key=key, param=k)
                raise PrbenchError(
                    f"{where}: {kind} {name!r} takes no parameter {k!r}; "
                    f"it takes {', '.join(accepted) or 'none'}",
                    hint=f"drop {how}, or choose a {kind} that takes it")
            unused.append(k)
            continue
        if v is not None:
            params.append((k, v))
    return CallSpec(kind, name, tuple(params), tuple(unused))
