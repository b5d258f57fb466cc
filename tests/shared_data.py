"""Where the project's shared folder of outside data is: ``$PRBENCH_SHARED/data/<name>``, then
``<checkout>/../shared/data/<name>``. Tests that need it skip with a message when it is absent
(a user's clone has no ``../shared``)."""

from __future__ import annotations

import os
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parents[1]


def shared_data(name: str, *required: str) -> Path | None:
    """The folder ``data/<name>`` of the shared folder holding every file of ``required``, or None."""
    candidates = []
    if os.environ.get("PRBENCH_SHARED"):
        candidates.append(Path(os.environ["PRBENCH_SHARED"]) / "data" / name)
    candidates.append(CHECKOUT.parent / "shared" / "data" / name)
    for c in candidates:
        if all((c / r).is_file() for r in required):
            return c
    return None


def missing_reason(name: str, what: str) -> str:
    return (f"{what} not found (looked in $PRBENCH_SHARED/data/{name} and <checkout>/../shared/data/{name}); "
            f"this test needs that folder")
