"""Whether progress bars show: one rule for every loop a person waits for.

A loop shows a bar when its caller asks for one (``progress=True``, the default of the API) and
``PRBENCH_NO_PROGRESS`` is unset, empty or ``0`` (surrounding blanks ignored); any other value
turns every bar off. ``prbench -q`` sets it to ``1`` for the duration of the command
(:func:`prbench.cli.setup_logging`), and the tests set it in ``conftest.py``. This module imports
nothing heavy (tqdm only when a bar is made), so the light parts of prbench can use it.
"""

from __future__ import annotations

import os
from typing import Iterable

__all__ = ["ENV_VAR", "progress_enabled", "progress_bar"]

#: the environment variable that turns every progress bar off
ENV_VAR = "PRBENCH_NO_PROGRESS"


def progress_enabled(progress: bool = True) -> bool:
    """True when a bar should show: ``progress`` and ``PRBENCH_NO_PROGRESS`` unset, "" or "0"."""
    return bool(progress) and os.environ.get(ENV_VAR, "").strip() in ("", "0")


def progress_bar(iterable: Iterable, total: int, desc: str, progress: bool = True, *, unit: str = "file"):
    """``iterable`` wrapped in a transient tqdm bar when :func:`progress_enabled`, else as it is."""
    if progress_enabled(progress):
        from tqdm.auto import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, leave=False)
    return iterable
