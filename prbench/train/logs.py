"""The training log file (``<out>/train.log``): every record of ``prbench.train`` at INFO and up,
whatever the console shows."""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger("prbench.train")


class _Forward(logging.Handler):
    """Passes records on to the parent logger's handlers (used while propagation is off)."""

    def __init__(self, parent: logging.Logger, level: int):
        super().__init__(level)
        self.parent = parent

    def emit(self, record: logging.LogRecord) -> None:
        self.parent.handle(record)


class _LogFile:
    """``train.log`` receives the engine's INFO records even when the console shows only warnings:
    the engine's logger is lowered to INFO and, if that would make the console chattier, stops
    propagating and forwards to its parent only what the console would have shown."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.file = logging.FileHandler(path, encoding="utf-8")
        self.file.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        self.file.setLevel(logging.INFO)
        self.level, self.propagate = log.level, log.propagate
        self.forward: logging.Handler | None = None
        effective = log.getEffectiveLevel()
        log.addHandler(self.file)
        if effective > logging.INFO:
            log.setLevel(logging.INFO)
            if log.parent is not None and log.propagate:
                self.forward = _Forward(log.parent, effective)
                log.addHandler(self.forward)
                log.propagate = False

    def close(self) -> None:
        log.removeHandler(self.file)
        self.file.close()
        if self.forward is not None:
            log.removeHandler(self.forward)
        log.setLevel(self.level)
        log.propagate = self.propagate
