"""``prbench card KIND NAME``: print a card fully resolved (base, profile, --set)."""

from __future__ import annotations

import argparse

import yaml

HELP = "print a method, dataset or table card fully resolved (base:, profile, --set)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kind", help="methods, datasets or tables")
    p.add_argument("name")
    p.add_argument("--profile", default=None, help="apply a profile (methods: paper, cpu, smoke)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key of the card, e.g. --set train.epochs=2")


def run(args: argparse.Namespace) -> int:
    from ..catalog import load_card
    from .listing import _kind

    kind = _kind(args.kind)
    card = load_card(kind, args.name, profile=args.profile, overrides=args.overrides)
    print(f"# {card.path}" + (f"  (profile {card.profile})" if card.profile else ""))
    print(yaml.safe_dump(card.data, sort_keys=False, default_flow_style=None, width=100), end="")
    return 0
