"""The names that moved, and where to (one table, as timm's deprecation map): the old attribute
paths of plugins and scripts written for earlier versions resolve for this release with a
DeprecationWarning that names the new path, and go in the next.

The new module is imported by name when an old path is first used, so a module of a lower layer
(``prbench.registry``) answers for a name that now lives in a higher one (``prbench.catalog``)
without importing it: the import graph keeps no circle (``tests/test_layers.py``)."""

from __future__ import annotations

import importlib
import warnings
from typing import Any, Callable

#: (old module, name) -> new module of the same name
MOVED: dict[tuple[str, str], str] = {
    **{("prbench.registry", n): "prbench.catalog"
       for n in ("METHODS", "BLOCKS", "LOSSES", "MINERS", "DATASETS", "TABLES")},
    ("prbench.cards", "load_card"): "prbench.catalog",
    ("prbench.cards", "profile_names"): "prbench.catalog",
    ("prbench.data.tuples", "progress_enabled"): "prbench.progress",
}


def module_getattr(module: str) -> Callable[[str], Any]:
    """The ``__getattr__`` of ``module``: its moved names, resolved with a warning."""

    def __getattr__(name: str) -> Any:
        new = MOVED.get((module, name))
        if new is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warnings.warn(f"{module}.{name} moved to {new}.{name}: import it from there "
                      f"(the old path goes in the next release)", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(new), name)

    return __getattr__
