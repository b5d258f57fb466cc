"""User-facing errors.

Every mistake a user can make (a typo in a name, a bad card, a corrupt file) raises a subclass of
:class:`PrbenchError`. The CLI prints its message, without a traceback, and exits non-zero; the
Python API lets it propagate. A message names the file or value, what is wrong, and the fix.
"""

from __future__ import annotations

import difflib
from typing import Iterable, Sequence


class PrbenchError(Exception):
    """An error caused by the user's input or environment, with a message meant for them."""

    exit_code = 2

    def __init__(self, message: str, hint: str | None = None):
        self.message = message
        self.hint = hint
        super().__init__(message if hint is None else f"{message}\n  hint: {hint}")


class UnknownNameError(PrbenchError, KeyError):
    """A name that is not in a registry (a method, dataset, loss, table, key ...)."""

    def __init__(self, kind: str, name: str, choices: Iterable[str], hint: str | None = None,
                 where: str | None = None):
        self.kind = kind
        self.name = name
        self.choices = sorted(set(map(str, choices)))
        close = difflib.get_close_matches(str(name), self.choices, n=3, cutoff=0.5)
        msg = f"unknown {kind} {name!r}" + (f" {where}" if where else "")
        if close:
            msg += f"; did you mean {' or '.join(repr(c) for c in close)}?"
        msg += f"\n  valid choices: {', '.join(self.choices) if self.choices else '(none)'}"
        PrbenchError.__init__(self, msg, hint)

    def __str__(self) -> str:  # KeyError would quote the message
        return Exception.__str__(self)


class CardError(PrbenchError):
    """A YAML card (method, dataset, table spec, profile) that cannot be used as written."""


class DataError(PrbenchError):
    """Problems with benchmark data; collects every problem of a tree so all are reported at once."""

    def __init__(self, problems: Sequence[str], what: str = "benchmark data", hint: str | None = None):
        self.problems = list(problems)
        n = len(self.problems)
        shown = self.problems[:50]
        more = f"\n  ... and {n - 50} more" if n > 50 else ""
        msg = f"{n} problem{'s' if n != 1 else ''} in {what}:\n" + "\n".join(f"  - {p}" for p in shown) + more
        super().__init__(msg, hint)
