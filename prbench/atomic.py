"""Atomic file writes and content hashes.

Nothing prbench writes is ever half-written: data goes to a temporary file in the same folder,
is flushed and fsynced, then renamed over the target (rename is atomic on POSIX and Windows).
A folder is published the same way: built under a temporary name, renamed at the end.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, IO, Iterator

from .errors import PrbenchError


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp/mkdtemp create owner-only (0600/0700) entries; published files and folders get the
# permissions an ordinary open()/mkdir() would give them (read once: os.umask is process-wide)
_UMASK = _read_umask()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # e.g. Windows: directories cannot be opened
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success fsync and rename it to ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if "r" in mode or "a" in mode:
        raise ValueError("atomic_open is for writing whole files")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with contextlib.suppress(OSError, NotImplementedError):
            os.chmod(tmp, 0o666 & ~_UMASK)
    except OSError as e:
        raise PrbenchError(f"cannot write {path}: {e.strerror or e}",
                           hint="check that the folder exists, is writable and has free space") from e
    tmp = Path(tmp)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(e, OSError):
            # true of this file only: what the caller wrote before it (a checkpoint) is still there
            raise PrbenchError(f"cannot write {path}: {e.strerror or e}",
                               hint=f"check free disk space and permissions; {path.name} was left as it was") from e
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def atomic_write_json(path: str | os.PathLike, obj: Any, **kwargs: Any) -> None:
    kwargs.setdefault("indent", 2)
    kwargs.setdefault("sort_keys", False)
    atomic_write_text(path, json.dumps(obj, **kwargs) + "\n")


def atomic_save(path: str | os.PathLike, writer: Callable[[IO], None], mode: str = "wb") -> None:
    """Call ``writer(file)`` on a temporary file and publish it atomically (np.save, torch.save)."""
    with atomic_open(path, mode) as f:
        writer(f)


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; rename it to ``path`` when the block succeeds.

    An interrupted block leaves only a ``.<name>.partial-*`` folder, never something that looks
    complete. With ``overwrite`` an existing ``path`` is replaced (moved aside, then deleted).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.partial-", dir=path.parent))
    with contextlib.suppress(OSError, NotImplementedError):
        os.chmod(tmp, 0o777 & ~_UMASK)
    try:
        yield tmp
        for root, _dirs, files in os.walk(tmp):
            for name in files:
                with open(os.path.join(root, name), "rb") as f:
                    os.fsync(f.fileno())
        if path.exists():
            if not overwrite:
                raise PrbenchError(f"{path} already exists", hint="remove it or pass --force")
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def stable_hash(obj: Any, length: int = 12) -> str:
    """A short hash of a JSON-serialisable object, independent of dict insertion order."""
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:length]
