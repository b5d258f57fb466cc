"""Standard streams that outlive their reader.

``prbench train ... 2>&1 | tee log`` and Ctrl-C: the terminal sends SIGINT to the whole pipeline,
``tee`` dies, and prbench's next progress update or message meets a closed pipe. Python raises
``BrokenPipeError`` at that write, wherever it happens (a tqdm refresh inside the training loop, the
signal handler's warning), and the error would unwind the training before it saves its checkpoint.
Output is never worth the work: :class:`PipeSafe` drops what can no longer be shown and lets the
program finish what it was doing (the checkpoint, the exit status of the signal).
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from typing import Iterator, TextIO


class PipeSafe:
    """A text stream proxy: writes and flushes that meet a closed pipe (``EPIPE``) are dropped
    from then on, and the file descriptor is pointed at ``/dev/null`` so that the interpreter's own
    flush at exit does not fail either. Everything else is the wrapped stream's."""

    def __init__(self, stream: TextIO):
        self._stream = stream
        self.broken = False

    def _drop(self) -> None:
        self.broken = True
        with contextlib.suppress(OSError, ValueError, AttributeError, io.UnsupportedOperation):
            fd = self._stream.fileno()
            null = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, fd)
            finally:
                os.close(null)

    def write(self, text: str) -> int:
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._drop()
        return len(text)

    def flush(self) -> None:
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._drop()

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextlib.contextmanager
def pipe_safe_streams() -> Iterator[None]:
    """``sys.stdout`` and ``sys.stderr`` wrapped in :class:`PipeSafe` for the block (tqdm bars and
    the logger made inside it write through them), the originals back afterwards."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = (s if s is None or isinstance(s, PipeSafe) else PipeSafe(s) for s in saved)
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved
