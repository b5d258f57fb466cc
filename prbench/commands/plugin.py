"""``prbench plugin check NAME``: the contracts of an installed plugin's methods and losses."""

from __future__ import annotations

import argparse

HELP = "check an installed plugin's methods and losses against prbench's contracts"
DESCRIPTION = """Check what a plugin registers against the contracts prbench's engine and evaluator rely on
(docs/plugins.md, "The contracts, checked before any data"), without a prbench checkout:

  every method card of the plugin, or that uses its blocks, model class or loss: the card resolves
  at every profile; one forward of its network on random clouds ((B, output_dim), finite, unit
  norm); in training mode every trainable parameter gets a gradient; in eval mode the same clouds
  give the same descriptors, each independent of its batch; its loss and miner resolve and the
  loss returns a finite scalar that gradients flow through;
  every loss the plugin registers: built with its defaults and called on random descriptors.

Exit 0 when everything passes, 1 when a check fails (each failure names the part and why).

examples:
  prbench plugin check prbench-gem                    # an installed distribution
  prbench --plugin mylab.blocks --cards ./cards plugin check mylab    # a package not installed
"""

PROFILES_CHECKED = ("paper", "cpu", "smoke", "regress")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["check"], help="check: run the contract checks")
    p.add_argument("name", metavar="NAME", help="the plugin: its distribution (prbench-gem) or its package (prbench_gem)")
    p.add_argument("--profile", default="smoke",
                   help="the profile the networks are built at for the forward checks (default smoke)")


def packages_of(name: str) -> set[str]:
    """The top-level packages of the distribution or package ``name``."""
    import importlib.util
    from importlib import metadata

    from ..errors import PrbenchError

    def norm(s: str) -> str:
        return s.lower().replace("-", "_").replace(".", "_")

    tops = {top for top, dists in metadata.packages_distributions().items() if norm(name) in map(norm, dists)}
    try:
        dist = metadata.distribution(name)
        tops |= {ep.value.split(":")[0].split(".")[0] for ep in dist.entry_points if ep.group.startswith("prbench")}
    except metadata.PackageNotFoundError:
        pass
    if not tops:
        try:
            if importlib.util.find_spec(name.split(".")[0]) is not None:
                tops = {name.split(".")[0]}
        except (ImportError, ValueError):
            pass
    if not tops:
        raise PrbenchError(f"no installed distribution or importable package {name!r}",
                           hint="pip install -e PATH_OF_THE_PLUGIN, or pass --plugin MODULE (and --cards DIR) "
                                "for a package that is not installed")
    return tops - {"prbench"}


def run(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from ..catalog import LOSSES, METHODS, load_card
    from ..cards import Card
    from ..contracts import check_loss, check_training
    from ..errors import PrbenchError
    from ..experiment import experiment
    from ..provenance import _packages_of

    packages = packages_of(args.name)
    rows: list[list[str]] = []

    def record(part: str, check: str, fn) -> bool:
        try:
            fn()
            rows.append([part, check, "ok", ""])
            return True
        except PrbenchError as e:
            rows.append([part, check, "FAILED", e.message + (f" ({e.hint})" if e.hint else "")])
            return False

    def of_plugin(entry) -> bool:
        return any(p in entry.source for p in packages) or any(p.replace("_", "-") in entry.source for p in packages)

    for entry in METHODS.entries():
        try:
            card = load_card("methods", entry.name, profile=args.profile)
            uses = _packages_of(card) & packages
        except PrbenchError as e:
            if of_plugin(entry):
                rows.append([f"method {entry.name}", f"card at {args.profile}", "FAILED", e.message])
            continue
        if not uses and not of_plugin(entry):
            continue
        part = f"method {entry.name}"
        for prof in PROFILES_CHECKED:
            record(part, f"card at {prof}", lambda prof=prof: load_card("methods", entry.name, profile=prof))
        if record(part, f"network and loss at {args.profile}", lambda: experiment(entry.name, "baseline", args.profile)):
            record(part, f"training at {args.profile}", lambda: check_training(card))
        else:
            rows.append([part, f"training at {args.profile}", "skipped", "the network or loss contract fails"])
    probe = Card("method", "plugin-check", "(prbench plugin check)",
                 {"model": {"output_dim": 16}, "train": {"positives": 2, "negatives": 8}})
    for entry in LOSSES.entries():
        module = getattr(entry.obj, "__module__", "") or ""
        if module.split(".")[0] not in packages:
            continue

        def loss_check(entry=entry):
            try:
                fn = LOSSES.build(entry.name)
            except TypeError as e:
                from ..contracts import ContractError

                raise ContractError(f"the loss {entry.name!r} cannot be built with its defaults: {e}",
                                    hint="register a factory whose parameters have defaults") from e
            check_loss(probe, entry.name, fn, where=f"plugin {args.name}")

        record(f"loss {entry.name}", "built with its defaults, called on random descriptors", loss_check)
    if not rows:
        raise PrbenchError(f"{args.name} (packages {', '.join(sorted(packages))}) registers no method or loss "
                           f"prbench can check", hint="prbench list methods / prbench list losses show where each "
                                                     "name comes from")
    print(tabulate(rows, headers=["part", "check", "result", "why"], tablefmt="github"))
    failed = sum(r[2] == "FAILED" for r in rows)
    print(f"\n{args.name}: {len(rows) - failed} of {len(rows)} checks passed")
    return 1 if failed else 0
