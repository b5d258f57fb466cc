"""YAML cards: load, ``base:`` inheritance, profiles, ``--set a.b=v`` overrides.

A card is a YAML mapping. ``base: other.yaml`` (a path relative to the card's own folder, or a
list of them, applied in order) inherits every key of the base; the card's own keys win, mappings
merge recursively, everything else is replaced. ``name`` (default: the file stem) and ``aliases``
are never inherited.

A card kind may keep profiles in ``_profiles.yaml`` beside its cards: a mapping from a profile name
(``paper``, ``cpu``, ``smoke``) to overrides applied to every card of that kind, and a card may add
its own under ``profiles: {<profile>: {...}}``. Resolution order: base(s) → card → kind-wide
profile → card's profile → ``--set``. Overrides refuse unknown keys and wrong types, so a typo in
``--set train.epoch=3`` fails at once with the valid keys.

This module reads files; which cards exist (the registries, the card folders, the plugins) and
which profiles apply to a card is :mod:`prbench.catalog`, whose :func:`~prbench.catalog.load_card`
resolves a card by name. :func:`register_cards` puts card files into a registry it is handed.
"""

from __future__ import annotations

import copy
import functools
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import yaml

from ._moved import module_getattr
from .errors import CardError, PrbenchError, UnknownNameError
from .registry import RegistryError

__all__ = [
    "Card", "CardRef", "Profile", "load_yaml", "load_card_file", "read_card_header", "read_profiles",
    "resolve_card", "register_cards", "deep_merge", "apply_overrides", "parse_override", "get_path",
]

NOT_INHERITED = ("name", "aliases")
#: top-level keys of a profile that describe it rather than override the card
PROFILE_META = ("summary", "description", "synthetic_size", "cpu_threads")

# load_card and profile_names moved to prbench.catalog (prbench/_moved.py)
__getattr__ = module_getattr(__name__)


@dataclass(frozen=True)
class CardRef:
    """A card registered by file: the registry holds the path, :func:`resolve_card` loads it."""

    path: Path

    def __str__(self) -> str:
        return str(self.path)


def load_yaml(path: str | Path) -> Any:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CardError(f"card file not found: {path}") from None
    except OSError as e:
        raise CardError(f"cannot read card {path}: {e.strerror or e}") from None
    try:
        return copy.deepcopy(_parse_yaml(text))
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise CardError(f"{path}{where} is not valid YAML: {getattr(e, 'problem', e)}") from None


#: libyaml's parser where PyYAML was built with it (the same documents, 5-10x faster)
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


@functools.lru_cache(maxsize=512)
def _parse_yaml(text: str) -> Any:
    """A YAML text parsed once per process (a table's resolution reads the same cards many times),
    keyed by its content, so an edited file is parsed again; callers get a deep copy."""
    return yaml.load(text, Loader=_LOADER)


def deep_merge(base: Mapping, over: Mapping) -> dict:
    """``over`` on top of ``base``: mappings merge recursively, other values replace."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_card_file(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict:
    """Load one card with its ``base:`` chain resolved (cycles are an error naming the chain)."""
    path = Path(path).resolve()
    if path in _chain:
        cycle = " -> ".join(p.name for p in (*_chain, path))
        raise CardError(f"base: cycle in cards: {cycle}", hint=f"remove one of the base: links ({path})")
    data = load_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise CardError(f"{path} must hold a YAML mapping (key: value), not {type(data).__name__}")
    bases = data.pop("base", None)
    if bases is None:
        return data
    if isinstance(bases, str):
        bases = [bases]
    if not isinstance(bases, list) or not all(isinstance(b, str) for b in bases):
        raise CardError(f"{path}: base: must be a file name or a list of file names, not {bases!r}")
    merged: dict = {}
    for b in bases:
        bpath = _base_path(path, b)
        if not bpath.is_file():
            raise CardError(f"{path}: base card {b!r} not found (looked for {bpath})",
                            hint="base: paths are relative to the card's own folder; 'prbench:<path>' "
                                 "names a card of prbench's card folders, e.g. prbench:methods/_base.yaml")
        inherited = load_card_file(bpath, (*_chain, path))
        for k in NOT_INHERITED:
            inherited.pop(k, None)
        merged = deep_merge(merged, inherited)
    return deep_merge(merged, data)


def _base_path(card: Path, base: str) -> Path:
    """``base`` relative to ``card``'s folder, or ``prbench:<path>`` relative to the card roots
    (so a plugin's card can inherit prbench's own ``methods/_base.yaml``)."""
    if base.startswith("prbench:"):
        from .paths import card_roots

        rel = base[len("prbench:"):].lstrip("/")
        candidates = [r / rel for r in card_roots()]
        for cand in candidates:
            for p in (cand, cand.with_suffix(".yaml")):
                if p.is_file():
                    return p
        return candidates[0] if candidates else Path(rel)
    bpath = card.parent / base
    return bpath if bpath.suffix else bpath.with_suffix(".yaml")


def read_card_header(path: Path) -> tuple[str, list[str], dict]:
    """Name, aliases and listing metadata of a card, from the file itself (no base resolution)."""
    data = load_yaml(path) or {}
    if not isinstance(data, dict):
        raise CardError(f"{path} must hold a YAML mapping, not {type(data).__name__}")
    name = str(data.get("name") or path.stem)
    aliases = data.get("aliases") or []
    if isinstance(aliases, str):
        aliases = [aliases]
    meta = {k: data[k] for k in ("title", "summary", "source") if k in data}
    return name, [str(a) for a in aliases], meta


def register_cards(registry, paths: Any, source: str, *, first_wins: bool = False,
                   warn: Callable[[str], None] | None = None) -> list[str]:
    """Register card files into ``registry`` as :class:`CardRef` entries; returns the names.

    ``paths``: a card file, a folder (its ``*.yaml``; files starting with ``_`` are bases, not
    cards), a list of either, or a callable that gives them; a path that does not exist is an error.
    ``first_wins`` (prbench's card folders, registered in search order): a name that is already
    registered is skipped and a taken alias dropped, silently, so an earlier card root (``--cards``,
    ``PRBENCH_CARDS``) wins. Otherwise (a plugin's cards) a taken name is refused: ``warn(message)``
    when given (the existing card is kept), else :class:`~prbench.registry.RegistryError`.
    """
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
        if first_wins:
            if name in registry:
                continue
            aliases = [a for a in aliases if a not in registry]
        try:
            registry.register(name, CardRef(f.resolve()), aliases=aliases, source=source, meta=meta)
            added.append(name)
        except RegistryError as e:
            if warn is None:
                raise
            warn(f"{source}: {e.message}; keeping the existing one")
    return added


# -- overrides ------------------------------------------------------------------------------------

def parse_override(text: str) -> tuple[list[str], Any]:
    """``'train.lr=1e-4'`` -> (['train', 'lr'], 0.0001). The value is read as YAML."""
    if "=" not in text:
        raise CardError(f"--set {text!r} is not of the form key.path=value",
                        hint="for example --set train.epochs=2 or --set loss.margin=0.6")
    key, raw = text.split("=", 1)
    parts = [p for p in key.strip().split(".")]
    if not key.strip() or any(not p for p in parts):
        raise CardError(f"--set {text!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return parts, value


def _type_name(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "a list", dict: "a mapping"}.get(type(v), type(v).__name__)


def _coerce(where: str, old: Any, new: Any) -> Any:
    """``new`` checked (and, for numbers, converted) against the type of ``old``."""
    if old is None or new is None:
        return new
    if isinstance(old, bool):
        if isinstance(new, bool):
            return new
    elif isinstance(old, (int, float)):
        if isinstance(new, str):  # YAML 1.1 reads '1e-5' as a string
            try:
                new = float(new) if isinstance(old, float) else int(new)
            except ValueError:
                pass
        if isinstance(new, (int, float)) and not isinstance(new, bool):
            if isinstance(old, int) and isinstance(new, float):
                if not new.is_integer():
                    raise CardError(f"{where} must be an integer, got {new!r}")
                return int(new)
            return float(new) if isinstance(old, float) else new
    elif isinstance(old, str):
        if isinstance(new, (str, int, float)) and not isinstance(new, bool):
            return str(new)
    elif isinstance(old, list):
        if isinstance(new, list):
            return new
    elif isinstance(old, dict):
        if isinstance(new, dict):
            out = dict(old)
            for k, v in new.items():
                if k not in old:
                    raise UnknownNameError("key", f"{where}.{k}", [f"{where}.{o}" for o in old])
                out[k] = _coerce(f"{where}.{k}", old[k], v)
            return out
    else:
        return new
    raise CardError(f"{where} must be {_type_name(old)} (it is {old!r} in the card), got {new!r}")


def apply_overrides(data: dict, overrides: Iterable[str | tuple[list[str], Any]],
                    what: str = "card", call_keys: Callable[[tuple[str, ...], dict], Iterable[str]] | None = None) -> dict:
    """Apply ``--set`` overrides to a resolved card; unknown keys and wrong types are errors.

    ``call_keys(path, section)``: for a section that names a registered call (``loss``,
    ``train.mining``), the parameters its target takes, which ``--set`` may add where the card does
    not set them (a plugin loss's own parameter); they are checked against the signature later
    (:func:`prbench.specs.resolve_call`)."""
    out = copy.deepcopy(data)
    for ov in overrides:
        parts, value = parse_override(ov) if isinstance(ov, str) else ov
        node: Any = out
        for i, key in enumerate(parts):
            where = ".".join(parts[: i + 1])
            if not isinstance(node, dict):
                raise CardError(f"--set {'.'.join(parts)}: {'.'.join(parts[:i])} in the {what} is "
                                f"{node!r}, not a mapping, so it has no key {key!r}")
            if key not in node and i == len(parts) - 1 and call_keys is not None and \
                    key in set(call_keys(tuple(parts[:i]), node) or ()):
                node[key] = value               # a parameter the section's call takes, not set by the card
                continue
            if key not in node:
                prefix = ".".join(parts[:i])
                choices = [f"{prefix}.{k}" if prefix else k for k in node]
                raise UnknownNameError("key", where, choices, where=f"in the {what}",
                                       hint="`prbench card KIND NAME` prints every key of a card")
            if i == len(parts) - 1:
                node[key] = _coerce(where, node[key], value)
            else:
                node = node[key]
    return out


def get_path(data: Mapping, dotted: str, default: Any = None) -> Any:
    node: Any = data
    for key in dotted.split("."):
        if not isinstance(node, Mapping) or key not in node:
            return default
        node = node[key]
    return node


# -- resolved cards -------------------------------------------------------------------------------

@dataclass
class Card:
    """A resolved card: its registry kind, canonical name, file and data."""

    kind: str
    name: str
    path: Path
    data: dict
    profile: str | None = None
    overrides: list[str] = field(default_factory=list)

    def __getitem__(self, key: str) -> Any:
        return self.data[key]

    def get(self, key: str, default: Any = None) -> Any:
        return get_path(self.data, key, default)

    def __contains__(self, key: str) -> bool:
        return key in self.data


@dataclass(frozen=True)
class Profile:
    """One profile of a ``_profiles.yaml``: its layer (the overrides it applies to every card of
    the kind) and what describes it: ``summary``, ``synthetic_size`` (the synthetic tree a run
    at this profile uses when ``--synthetic`` names none) and ``cpu_threads`` (torch's CPU threads
    when ``--threads`` is not given; none: torch's choice). These are not card keys."""

    name: str
    layer: Any                      # the mapping as written (its meta keys are skipped when applied)
    path: Path
    summary: str = ""
    synthetic_size: str | None = None
    cpu_threads: int | None = None


def read_profiles(path: str | Path) -> dict[str, Profile]:
    """The profiles of a ``_profiles.yaml``, in the file's order."""
    path = Path(path)
    data = load_yaml(path) or {}
    if not isinstance(data, dict):
        raise CardError(f"{path} must hold a mapping from profile names to their settings")
    out = {}
    for name, layer in data.items():
        meta = layer if isinstance(layer, dict) else {}
        threads = meta.get("cpu_threads")
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise CardError(f"{path}: profile {name!r}: cpu_threads must be a whole number >= 1, not {threads!r}")
        size = meta.get("synthetic_size")
        out[str(name)] = Profile(str(name), layer, path, str(meta.get("summary", "") or ""),
                                 None if size is None else str(size), threads)
    return out


def resolve_card(kind: str, name: str, aliases: Iterable[str], path: Path, *, profile: str | None = None,
                 profiles: Mapping[str, Profile] | None = None, overrides: Iterable[str] = (),
                 call_keys: Callable[[tuple[str, ...], dict], Iterable[str]] | None = None) -> Card:
    """The card ``path`` resolved: base chain, profile, then ``--set`` overrides. ``kind`` (the
    registry's, e.g. ``method``), ``name`` and ``aliases`` are the registered ones; ``profiles``
    are the kind-wide profiles that apply to this card (a card's own ``profiles:`` add to them)."""
    data = {"name": name, "aliases": list(aliases), **load_card_file(path)}
    data["name"], data["aliases"] = name, list(aliases)
    own_profiles = data.pop("profiles", None) or {}
    if profile is not None:
        kind_profiles = dict(profiles or {})
        valid = list(kind_profiles) or list(own_profiles)
        if profile not in valid:
            raise UnknownNameError("profile", profile, valid)
        kind_profile = kind_profiles.get(profile)
        layers = ((kind_profile.layer if kind_profile else None, kind_profile.path if kind_profile else None),
                  (own_profiles.get(profile), path))
        for layer, src in layers:
            if layer:
                if not isinstance(layer, dict):
                    raise CardError(f"{src}: profile {profile!r} must be a mapping")
                data = _apply_layer(data, layer, f"profile {profile!r} in {src}")
    data = apply_overrides(data, list(overrides), what=f"{kind} card {name!r}", call_keys=call_keys)
    return Card(kind, name, path, data, profile, list(overrides))


def _apply_layer(data: dict, layer: Mapping, what: str) -> dict:
    """A profile layer: like overrides (known keys only), but mappings merge recursively."""
    out = copy.deepcopy(data)

    def walk(node: dict, over: Mapping, prefix: str) -> None:
        for k, v in over.items():
            if not prefix and k in PROFILE_META:
                continue
            where = f"{prefix}.{k}" if prefix else k
            if k not in node:
                raise UnknownNameError("key", where, [f"{prefix}.{n}" if prefix else n for n in node],
                                       where=f"set by {what}")
            if isinstance(v, Mapping) and isinstance(node[k], dict):
                walk(node[k], v, where)
            else:
                node[k] = _coerce(where, node[k], v)

    walk(out, layer, "")
    return out
