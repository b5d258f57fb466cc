"""``prbench list KIND [PATTERN ...]``: what is registered, with aliases and where it comes from."""

from __future__ import annotations

import argparse

from tabulate import tabulate

from ..errors import UnknownNameError

HELP = "list registered methods, losses, datasets, tables, blocks, miners or profiles"
DESCRIPTION = """List what prbench knows, with aliases and where each name comes from.

examples:
  prbench list datasets
  prbench list methods 'pn_vlad*'
  prbench list losses
"""

KINDS = ["methods", "losses", "datasets", "tables", "blocks", "miners", "perturbations", "profiles"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kind", nargs="?", default=None, help=f"one of: {', '.join(KINDS)} (none: the kinds, with counts)")
    p.add_argument("patterns", nargs="*", metavar="PATTERN", help="glob filters on names, e.g. 'pn_vlad*'")


def _kind(name: str) -> str:
    n = name.strip().lower()
    if n in KINDS:
        return n
    if n + "s" in KINDS:
        return n + "s"
    raise UnknownNameError("kind to list", name, KINDS)


def _broken(kind: str, e, error) -> list:
    """The row of a card that cannot be loaded: its name, where it comes from and why, so that one
    broken card (a plugin's) never hides the others."""
    import logging

    logging.getLogger("prbench.plugins").warning("warning: %s %r (%s) cannot be loaded: %s%s", kind, e.name,
                                                 e.source, error.message, f" ({error.hint})" if error.hint else "")
    return [e.name, ", ".join(e.aliases) or "-", f"(broken: {error.message.splitlines()[0]})"]


def _rows_datasets(entries):
    from ..catalog import load_card
    from ..errors import PrbenchError

    rows = []
    for e in entries:
        try:
            card = load_card("datasets", e.name).data
        except PrbenchError as err:
            rows.append(_broken("dataset", e, err) + ["", "-", "-", e.source])
            continue
        role = "test only" if not card.get("runs", {}).get("train") else "train + test"
        rows.append([e.name, ", ".join(e.aliases) or "-", card.get("title", ""), card.get("source", ""),
                     card.get("twin") or card.get("twin_of") or "-", role, e.source])
    return ["name", "aliases", "title", "data", "twin", "role", "from"], rows


def _rows_methods(entries):
    from ..catalog import load_card
    from ..errors import PrbenchError
    from ..models import count_parameters

    rows = []
    for e in entries:
        try:
            card = load_card("methods", e.name).data
            params = count_parameters(e.name, profile="paper")
        except PrbenchError as err:
            rows.append(_broken("method", e, err) + ["–", "-", e.source])
            continue
        loss = card.get("loss", {}).get("name", "-") if isinstance(card.get("loss"), dict) else card.get("loss", "-")
        rows.append([e.name, ", ".join(e.aliases) or "-", card.get("title", ""), f"{params / 1e6:.2f} M",
                     loss, e.source])
    return ["name", "aliases", "title", "parameters (paper)", "default loss", "from"], rows


def _rows_tables(entries):
    from ..catalog import load_card
    from ..errors import PrbenchError

    rows = []
    for e in entries:
        try:
            card = load_card("tables", e.name).data
        except PrbenchError as err:
            rows.append(_broken("table", e, err) + [e.source])
            continue
        rows.append([e.name, ", ".join(e.aliases) or "-", card.get("title", ""), e.source])
    return ["name", "aliases", "title", "from"], rows


def _summary(doc: str | None) -> str:
    """A docstring's first paragraph on one line (not its first line: that may stop mid-sentence)."""
    lines = []
    for line in (doc or "").strip().splitlines():
        if not line.strip():
            break
        lines.append(line.strip())
    return " ".join(lines)


def _rows_code(entries):
    rows = []
    for e in entries:
        rows.append([e.name, ", ".join(e.aliases) or "-", _summary(getattr(e.obj, "__doc__", None)), e.source])
    return ["name", "aliases", "summary", "from"], rows


def _kinds() -> int:
    """``prbench list`` alone: what there is to list, and how many of each."""
    from ..catalog import get_registry, profile_list

    rows = [[k, len(profile_list()) if k == "profiles" else len(get_registry(k).names())] for k in KINDS]
    print(tabulate(rows, headers=["kind", "names"]))
    print("\nprbench list KIND [PATTERN ...] lists one kind, e.g. prbench list methods 'pn_vlad*'")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.kind is None:
        return _kinds()
    kind = _kind(args.kind)
    if kind == "profiles":
        from ..catalog import profile_list, profiles_file

        if profiles_file() is None:
            print("no profiles defined")
            return 0
        print(tabulate([[p.name, p.summary] for p in profile_list()], headers=["profile", "summary"]))
        return 0
    from ..catalog import get_registry

    reg = get_registry(kind)
    pats = args.patterns or None
    entries = reg.entries(pats)
    if pats and not entries:
        # a pattern without wildcards that matches nothing is most likely a typo
        for p in pats:
            if not any(c in p for c in "*?["):
                reg.canonical(p)
    rows_fn = {"datasets": _rows_datasets, "methods": _rows_methods, "tables": _rows_tables}.get(kind, _rows_code)
    headers, rows = rows_fn(entries)
    print(tabulate(rows, headers=headers))
    return 0
