"""Imported by prbench through the ``prbench.plugins`` entry point: registers the plugin's blocks
and losses with prbench's own decorators."""

from . import gem, losses  # noqa: F401
