"""``prbench card [KIND] NAME``: print a card fully resolved (base, profile, --set)."""

from __future__ import annotations

import argparse

import yaml

HELP = "print a method, dataset or table card fully resolved (base:, profile, --set)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("names", nargs="+", metavar="[KIND] NAME",
                   help="the card's name (a method, dataset or table), after its kind (methods, datasets or "
                        "tables) where the name is one of several kinds")
    p.add_argument("--profile", default=None, help="apply a profile (methods: paper, cpu, smoke)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the card, e.g. --set train.epochs=2")


def _kind_and_name(names: list[str]) -> tuple[str, str]:
    """``[KIND] NAME`` as given: ``card soe`` finds the kind whose registry holds ``soe``."""
    from ..catalog import CARD_KINDS, get_registry
    from ..errors import PrbenchError, UnknownNameError
    from .listing import _kind

    if len(names) == 2:
        return _kind(names[0]), names[1]
    if len(names) > 2:
        raise PrbenchError(f"prbench card takes [KIND] NAME, got {' '.join(names)!r}",
                           hint="e.g. prbench card soe --profile cpu, or prbench card tables baseline")
    name = names[0]
    found, every = [], []
    for kind in CARD_KINDS:
        reg = get_registry(kind)
        every += reg.names()
        try:
            reg.canonical(name)
            found.append(kind)
        except UnknownNameError:
            pass
    if not found:
        raise UnknownNameError("card", name, every, hint="prbench list methods (datasets, tables) lists them")
    if len(found) > 1:
        raise PrbenchError(f"{name!r} names a card of several kinds ({', '.join(found)})",
                           hint=f"name the kind: prbench card {found[0]} {name}")
    return found[0], name


def run(args: argparse.Namespace) -> int:
    from ..catalog import load_card

    kind, name = _kind_and_name(args.names)
    card = load_card(kind, name, profile=args.profile, overrides=args.overrides)
    print(f"# {card.path}" + (f"  (profile {card.profile})" if card.profile else ""))
    print(yaml.safe_dump(card.data, sort_keys=False, default_flow_style=None, width=100), end="")
    return 0
