"""Where the benchmark comes from (the real tree or the synthetic stand-in), which dataset cards
apply to it, and the protocols (``datasets/_protocols.yaml``)."""

from __future__ import annotations

import copy
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from ..errors import CardError, PrbenchError, UnknownNameError
from .synthetic.knobs import SIZES

log = logging.getLogger("prbench.data")
_logged: set[tuple[str, str]] = set()  # each real -> synthetic mapping is said once


@dataclass(frozen=True)
class Source:
    """A benchmark tree: ``root`` is its ``benchmark_datasets`` folder. ``pending``: the synthetic
    tree that ``--synthetic`` would generate there first (a dry run's source: nothing at ``root`` yet)."""

    root: Path
    synthetic: bool = False
    size: str | None = None
    seed: int | None = None
    pending: bool = False

    def describe(self) -> str:
        if self.synthetic:
            extra = f" (size {self.size}, seed {self.seed})" if self.size is not None else ""
            return f"synthetic benchmark {self.root}{extra}" + (", not generated yet" if self.pending else "")
        return f"benchmark {self.root}"


def resolve_source(data_root: str | os.PathLike | Source | None = None, *, synthetic: bool = False,
                   size: str = "cpu", seed: int = 0, generate: bool = True) -> Source:
    """The tree to read: the real benchmark (``data_root``, ``$PRBENCH_DATA_ROOT`` or the default
    data root; see :func:`prbench.data.runs.find_data_root`) or, with ``synthetic``, the
    synthetic stand-in: ``data_root`` if given (a tree written by ``prbench synth``), else the one
    of ``size``/``seed`` under the data home, generated on first use (not ``generate``: a
    ``pending`` source where it would be generated, for a dry run)."""
    from .runs import find_data_root

    if isinstance(data_root, Source):
        return data_root
    if synthetic:
        if data_root is not None and str(data_root) != "":
            from .synthetic import tree_info

            try:
                root = find_data_root(data_root)
            except PrbenchError as e:   # its hint is for the real benchmark ("or pass --synthetic")
                raise PrbenchError(f"{e.message} (with --synthetic, --data-root names a tree written by "
                                   "prbench synth)",
                                   hint=f"write one there with prbench synth --out {data_root} --size smoke "
                                        "(or cpu, full), or drop --data-root to use the synthetic tree prbench "
                                        "generates on first use") from None
            info = tree_info(root) or {}       # a tree written by prbench synth says its size and seed
            return Source(root, True, info.get("size"), info.get("seed"))
        if size not in SIZES:
            raise UnknownNameError("synthetic size", size, SIZES)
        from .synthetic import current_tree, default_tree, ensure_tree

        if not generate and current_tree(size=size, seed=seed) is None:
            return Source(default_tree(size=size, seed=seed), True, size, seed, pending=True)
        return Source(Path(ensure_tree(size=size, seed=seed)), True, size, seed)
    return Source(find_data_root(data_root), False)


def _card(name: str) -> dict:
    from .runs import dataset_card

    return dataset_card(name)


def dataset_names(names: str | Iterable[str] | None, *, synthetic: bool) -> list[str]:
    """Canonical dataset names; with ``synthetic`` each real name maps to its card's ``twin``
    (``oxford -> synth-oxford``), and synthetic names pass through. Every name is checked first,
    so a typo fails with the valid choices and a close match."""
    from ..catalog import DATASETS

    if names is None:
        return []
    canon = DATASETS.resolve_list(names)
    if not synthetic:
        return canon
    out: list[str] = []
    for n in canon:
        card = _card(n)
        if card.get("source") == "synthetic":
            mapped = n
        else:
            twin = card.get("twin")
            if not twin:
                raise CardError(f"dataset {n!r} has no synthetic twin (datasets/{n}.yaml has no 'twin:')",
                                hint="run it on the real data (without --synthetic)")
            mapped = DATASETS.canonical(twin)
            if (n, mapped) not in _logged:
                _logged.add((n, mapped))
                log.info("%s -> %s", n, mapped)
        if mapped not in out:
            out.append(mapped)
    return out


def _protocols_file() -> Path:
    from ..paths import card_dirs

    for folder in card_dirs("datasets"):
        f = folder / "_protocols.yaml"
        if f.is_file():
            return f
    raise CardError("datasets/_protocols.yaml not found in any card folder",
                    hint="reinstall prbench or pass --cards DIR with a datasets/_protocols.yaml")


def protocols() -> dict[str, dict]:
    """Every protocol of ``datasets/_protocols.yaml``, by name."""
    from ..cards import load_yaml

    path = _protocols_file()
    data = load_yaml(path) or {}
    if not isinstance(data, dict):
        raise CardError(f"{path} must map protocol names to protocols")
    return data


def protocol(name: str) -> dict:
    """One protocol (``baseline``, ``refine``) with its ``name``; a typo gets a close match."""
    table = protocols()
    key = str(name).strip().lower()
    if key not in table:
        raise UnknownNameError("protocol", name, table, hint="protocols live in datasets/_protocols.yaml")
    out = copy.deepcopy(table[key])
    out["name"] = key
    for k in ("train", "evaluate"):
        out.setdefault(k, [])
    return out


def protocol_names(names: str | Iterable[str]) -> list[str]:
    """Canonical protocol names from a comma-separated string or a list, all checked first."""
    if isinstance(names, str):
        names = [n for n in names.split(",") if n.strip()]
    out = []
    for n in names:
        p = protocol(n)["name"]
        if p not in out:
            out.append(p)
    return out
