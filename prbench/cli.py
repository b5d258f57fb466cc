"""The ``prbench`` command.

One command with subcommands; each lives in ``prbench/commands/<module>.py`` and provides
``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``. Command modules import
heavy libraries (torch, sklearn) inside ``run`` so that ``prbench --help`` stays instant.

Every user-facing failure is a :class:`~prbench.errors.PrbenchError`: printed without a traceback
(``-v`` adds it), exit status 2. Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import warnings
from typing import Sequence

from . import __version__
from .errors import PrbenchError, UnknownNameError

#: subcommand -> module under prbench.commands, in the order ``--help`` lists them
COMMANDS: dict[str, str] = {
    "list": "listing",
    "card": "card",
    "synth": "synth",
    "prepare": "prepare",
    "eval": "evaluate",
    "train": "train",
    "run": "run",
    "runs": "runs",
    "tables": "tables",
    "regress": "regress",
    "robust": "robust",
    "import": "import_weights",
    "export": "export_weights",
    "plugin": "plugin",
    "gpu-check": "gpucheck",
}

log = logging.getLogger("prbench")


def _available_commands() -> dict[str, object]:
    mods = {}
    for name, module in COMMANDS.items():
        try:
            mods[name] = importlib.import_module(f"prbench.commands.{module}")
        except ModuleNotFoundError as e:
            if e.name != f"prbench.commands.{module}":
                raise
    return mods


class _Parser(argparse.ArgumentParser):
    """argparse, but an unknown subcommand gets prbench's close-match message."""

    def error(self, message: str):  # noqa: D401
        self.print_usage(sys.stderr)
        self.exit(2, f"prbench: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="prbench",
        description="Benchmark suite for LiDAR point-cloud place recognition "
                    "(PointNetVLAD, PCAN, PN++VLAD, SOE-Net) on the PointNetVLAD benchmark.",
    )
    parser.add_argument("--version", action="version", version=f"prbench {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("general options")
    g.add_argument("-v", "--verbose", action="count", default=0, help="more output (-vv: debug)")
    g.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors, no progress bars")
    g.add_argument("--cards", action="append", default=[], metavar="DIR",
                   help="extra card folder (laid out like a checkout: methods/, datasets/, results/specs/)")
    g.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import a plugin module for this command (it registers methods, losses, ...)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, mod in _available_commands().items():
        p = sub.add_parser(name, help=mod.HELP.replace("%", "%%"), description=getattr(mod, "DESCRIPTION", mod.HELP),
                           parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        # a command's numeric mode (prbench/numerics.py): NUMERICS in its module, else the default
        p.set_defaults(_run=mod.run, _numerics=getattr(mod, "NUMERICS", None))
    return parser


def _subparser(parser: argparse.ArgumentParser, command: str | None):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:
            return action.choices[command]
    return None


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time of the record (it may be swapped by a caller)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass

    def emit(self, record):
        # a message while a progress bar is drawn (the signal handler's warning) gets its own line:
        # tqdm.write clears the bar, prints, and redraws it below
        tqdm_std = sys.modules.get("tqdm.std")
        if tqdm_std is not None and len(getattr(tqdm_std.tqdm, "_instances", ())):
            try:
                tqdm_std.tqdm.write(self.format(record), file=sys.stderr)
            except Exception:  # noqa: BLE001 - as logging.StreamHandler.emit
                self.handleError(record)
            return
        super().emit(record)


def _plugin_warnings_to_the_log(show):
    """``warnings.showwarning`` that prints a plugin's warning as one line of the log (what failed
    and why) and hands any other to ``show``, Python's own."""
    from .registry import PluginWarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, PluginWarning):
            logging.getLogger("prbench.plugins").warning("warning: %s", message)
        else:
            show(message, category, filename, lineno, file, line)

    return showwarning


def setup_logging(verbose: int, quiet: bool):
    """Point the ``prbench`` logger at stderr; returns what to hand to `restore_logging`."""
    root = logging.getLogger("prbench")
    saved = (list(root.handlers), root.level, root.propagate, os.environ.get("PRBENCH_NO_PROGRESS"))
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(message)s" if verbose < 2 else
                                           "%(asctime)s %(name)s %(levelname)s: %(message)s"))
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
    if quiet:
        os.environ.setdefault("PRBENCH_NO_PROGRESS", "1")
    return saved


def restore_logging(saved) -> None:
    """Undo `setup_logging`, so that `main()` called in-process (tests, notebooks) leaves logging as it was."""
    root = logging.getLogger("prbench")
    root.handlers[:], level, root.propagate, no_progress = saved
    root.setLevel(level)
    if no_progress is None:
        os.environ.pop("PRBENCH_NO_PROGRESS", None)


_GLOBAL_FLAGS = {"-q", "--quiet", "-v", "-vv", "-vvv", "--verbose"}
_GLOBAL_WITH_VALUE = {"--cards", "--plugin"}


def _global_options_after_command(argv: list[str]) -> list[str]:
    """``prbench -q run ...`` means ``prbench run -q ...``: the general options belong to every
    subcommand, so ones given before it are moved after it."""
    moved, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in _GLOBAL_FLAGS or any(a.startswith(f + "=") for f in _GLOBAL_WITH_VALUE):
            moved.append(a)
            i += 1
        elif a in _GLOBAL_WITH_VALUE and i + 1 < len(argv):
            moved += argv[i:i + 2]
            i += 2
        else:
            break
    if not moved or i >= len(argv) or argv[i].startswith("-"):
        return argv
    return [argv[i], *moved, *argv[i + 1:]]


def main(argv: Sequence[str] | None = None) -> int:
    from ._streams import pipe_safe_streams

    with pipe_safe_streams():    # a reader that goes away (`| head`, `| tee` and Ctrl-C) loses output, not work
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    argv = _global_options_after_command(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    # an unknown subcommand: say what the valid ones are and the closest one
    first = next((a for a in argv if not a.startswith("-")), None)
    if first is not None and first not in COMMANDS and not any(a in ("-h", "--help", "--version") for a in argv[:1]):
        err = UnknownNameError("command", first, _available_commands())
        print(f"prbench: error: {err}", file=sys.stderr)
        return 2
    args, extras = parser.parse_known_args(argv)
    if extras:
        sub = _subparser(parser, getattr(args, "command", None))
        options = sorted({o for a in sub._actions for o in a.option_strings}) if sub else []
        bad = extras[0]
        err = UnknownNameError("option", bad, options, where=f"for 'prbench {args.command}'" if sub else None,
                               hint=f"prbench {args.command or ''} --help lists the options".replace("  ", " "))
        print(f"prbench: error: {err}", file=sys.stderr)
        return 2
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    if args.quiet and args.verbose:
        print("prbench: error: -q/--quiet and -v/--verbose contradict each other; pass one of them",
              file=sys.stderr)
        return 2
    saved_logging = setup_logging(args.verbose, args.quiet)
    shown = warnings.catch_warnings()
    shown.__enter__()
    warnings.showwarning = _plugin_warnings_to_the_log(warnings.showwarning)
    try:
        from .numerics import pin, requested_mode

        # before any plugin or command imports torch: MKL and ATen choose their kernels once
        if pin(args._numerics).get("mode") == "invalid":
            requested_mode()           # PRBENCH_NUMERICS has a bad value: its clear error
        from .catalog import rescan_cards
        from .paths import add_card_root
        from .plugins import import_plugin_modules

        for d in args.cards:
            add_card_root(d)
        if args.cards:
            rescan_cards()
        import_plugin_modules(args.plugin)
        return int(args._run(args) or 0)
    except PrbenchError as e:
        if args.verbose:
            log.exception("traceback:")
        print(f"prbench: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt as e:
        ckpt = getattr(e, "checkpoint", None)   # prbench.train.TrainingInterrupted saved one first
        print("prbench: interrupted" + (f"; checkpoint {ckpt} saved, run the same command again to continue"
                                        if ckpt else ""), file=sys.stderr)
        return 128 + int(getattr(e, "signum", 2))
    except BrokenPipeError:  # a stream not behind prbench._streams.PipeSafe (`prbench list | head`)
        return 0
    finally:
        shown.__exit__(None, None, None)
        restore_logging(saved_logging)
        if args.cards:
            from .catalog import rescan_cards
            from .paths import remove_card_root

            for d in args.cards:
                remove_card_root(d)
            rescan_cards()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
