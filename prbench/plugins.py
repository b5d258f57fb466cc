"""Third-party plugins.

Entry-point discovery (one group per registry kind, e.g. ``prbench.methods``, and one
``prbench.plugins`` group) is the plugins issue; this module already holds the two hooks the rest
of prbench calls: :func:`load_plugins` (after a registry loads its built-ins) and
:func:`import_plugin_modules` (``--plugin MODULE`` on the command line).
"""

from __future__ import annotations

import importlib
from typing import Iterable

from .errors import PrbenchError


def load_plugins(registry) -> None:  # noqa: ARG001 - entry-point discovery comes with issue 7
    return None


def import_plugin_modules(modules: Iterable[str]) -> None:
    """Import each module named with ``--plugin``; its import registers what it provides."""
    for mod in modules:
        try:
            importlib.import_module(mod)
        except Exception as e:  # noqa: BLE001 - the user asked for this module explicitly
            raise PrbenchError(f"--plugin {mod}: cannot import it: {type(e).__name__}: {e}",
                               hint="check the module path and that its package is installed") from e
