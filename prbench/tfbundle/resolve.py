"""Which checkpoint a path names: a V2 checkpoint's prefix from the prefix, a file or a folder.

A V2 checkpoint ``<prefix>`` is the files ``<prefix>.index`` and ``<prefix>.data-NNNNN-of-MMMMM``
(and often ``<prefix>.meta``). :func:`resolve_checkpoint` accepts the prefix, any of those files,
or a folder: one holding a ``checkpoint`` state file (a text-format CheckpointState; a path on the
authors' machine in it falls back to the file of the same name beside it, with a warning) or
exactly one ``*.index`` file. A V1 (pre-2017) checkpoint or a stray file gets an error that says
what it is and how to convert it.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

from .sstable import _FOOTER, _MAGIC, CheckpointFormatError

log = logging.getLogger("prbench.tfbundle")

_SHARD_RE = re.compile(r"\.data-(\d{5})-of-(\d{5})$")
_V2_HINT = ("re-save it as a V2 checkpoint with TensorFlow: "
            "tf.compat.v1.train.Saver(write_version=tf.compat.v1.train.SaverDef.V2).save(sess, prefix)")


def _index_of(prefix: Path) -> Path:
    return prefix.with_name(prefix.name + ".index")


def _strip_bundle_suffix(p: Path) -> Path | None:
    name = p.name
    if name.endswith(".index"):
        return p.with_name(name[:-len(".index")])
    if name.endswith(".meta"):
        return p.with_name(name[:-len(".meta")])
    m = _SHARD_RE.search(name)
    if m:
        return p.with_name(name[:m.start()])
    return None


def _has_table_magic(p: Path) -> bool:
    try:
        with open(p, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < _FOOTER:
                return False
            f.seek(-8, os.SEEK_END)
            return int.from_bytes(f.read(8), "little") == _MAGIC
    except OSError:
        return False


def _not_v2(p: Path) -> CheckpointFormatError:
    idx = _index_of(p)
    if _has_table_magic(p):
        return CheckpointFormatError(
            f"{p} is a TensorFlow V1 (pre-2017) checkpoint: a single table file with no {idx.name} "
            "beside it; prbench reads V2 checkpoints only", _V2_HINT)
    return CheckpointFormatError(
        f"{p} is not a TensorFlow V2 checkpoint: there is no {idx} beside it, and the file does not look "
        "like a V1 (pre-2017) checkpoint either",
        "pass the prefix of a V2 checkpoint (the path without .index), its .index file, or its folder; "
        "a V1 checkpoint must be converted: " + _V2_HINT)


_ESC = re.compile(rb"\\(x[0-9a-fA-F]{1,2}|[0-7]{1,3}|.)", re.S)
_SIMPLE_ESC = {b"n": b"\n", b"t": b"\t", b"r": b"\r", b"a": b"\a", b"b": b"\b", b"f": b"\f", b"v": b"\v"}


def _unescape(raw: bytes) -> str:
    def sub(m: re.Match) -> bytes:
        s = m.group(1)
        if s[:1] == b"x":
            return bytes([int(s[1:], 16)])
        if s[:1].isdigit():
            return bytes([int(s, 8) & 0xFF])
        return _SIMPLE_ESC.get(s, s)  # \\ \" \' \? -> the character itself

    return _ESC.sub(sub, raw).decode("utf-8", "surrogateescape")


_STATE_LINE = re.compile(rb'^\s*(\w+)\s*:\s*"((?:[^"\\]|\\.)*)"\s*$', re.S)


def _state_paths(state: Path) -> dict[str, list[str]]:
    """The quoted string fields of a ``checkpoint`` state file (a text-format CheckpointState)."""
    try:
        lines = state.read_bytes().splitlines()
    except OSError as e:
        raise CheckpointFormatError(f"cannot read checkpoint state file {state}: {e.strerror or e}") from e
    fields: dict[str, list[str]] = {}
    for line in lines:
        m = _STATE_LINE.match(line)
        if m:
            fields.setdefault(m.group(1).decode("ascii"), []).append(_unescape(m.group(2)))
    return fields


def _from_folder(folder: Path) -> Path:
    state = folder / "checkpoint"
    if state.is_file():
        fields = _state_paths(state)
        named_list = fields.get("model_checkpoint_path") or fields.get("all_model_checkpoint_paths")
        if not named_list:
            raise CheckpointFormatError(f"checkpoint state file {state} names no model_checkpoint_path",
                                        "it should hold a line like model_checkpoint_path: \"model.ckpt\"")
        named = named_list[-1]
        cand = Path(named)
        if not cand.is_absolute():  # TF resolves relative paths against the state file's folder
            cand = folder / cand
        if _index_of(cand).is_file():
            return cand
        # a path on the authors' machine: use the file of the same name shipped beside the state file
        beside = folder / re.split(r"[\\/]", named)[-1]
        if beside != cand and _index_of(beside).is_file():
            log.warning("%s names checkpoint %s, which does not exist here; using %s beside it",
                        state, named, beside)
            return beside
        for p in (cand, beside):
            if p.is_file():
                raise _not_v2(p)
        tried = f"{_index_of(cand)}" + (f" nor {_index_of(beside)}" if beside != cand else "")
        raise CheckpointFormatError(
            f"checkpoint state file {state} names checkpoint {named!r}, but neither {tried} exists",
            "copy the checkpoint's .index and .data-* files into that folder, or pass the checkpoint prefix "
            "directly")
    indexes = sorted(folder.glob("*.index"))
    if len(indexes) == 1:
        return _strip_bundle_suffix(indexes[0])
    if len(indexes) > 1:
        listing = "\n".join(f"    {p}" for p in indexes)
        raise CheckpointFormatError(
            f"folder {folder} holds {len(indexes)} checkpoints and no 'checkpoint' file saying which to use:\n"
            f"{listing}", "pass one of them (its .index file or prefix) instead of the folder")
    raise CheckpointFormatError(
        f"folder {folder} holds no TensorFlow checkpoint: no 'checkpoint' state file and no *.index file",
        "pass the checkpoint's prefix, its .index file, or the folder it was saved in")


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """The prefix of the V2 checkpoint that ``path`` names.

    ``path`` may be the prefix, any of its files (.index, .data-*, .meta), or a folder holding a
    ``checkpoint`` state file (a foreign absolute path in it falls back to the same file name beside
    it, with a warning) or exactly one ``*.index`` file.
    """
    p = Path(os.fspath(path)).expanduser()
    if p.is_dir():
        return _from_folder(p)
    stripped = _strip_bundle_suffix(p)
    prefix = stripped if stripped is not None else p
    if _index_of(prefix).is_file():
        return prefix
    if stripped is not None and p.exists():
        raise CheckpointFormatError(
            f"{p} belongs to checkpoint {prefix}, but its index {_index_of(prefix)} is missing",
            "copy the .index file too: a V2 checkpoint is unreadable without it")
    if p.is_file():
        raise _not_v2(p)
    hint = "check the path"
    if p.parent.is_dir():
        near = sorted(x.name for x in p.parent.glob("*.index"))[:5]
        if near:
            hint += "; checkpoints in that folder: " + ", ".join(n[:-len(".index")] for n in near)
    raise CheckpointFormatError(f"checkpoint {p} does not exist (no such file, folder or {_index_of(prefix).name})",
                                hint)


def _shard_path(prefix: Path, shard: int, num_shards: int) -> Path:
    return prefix.with_name(f"{prefix.name}.data-{shard:05d}-of-{num_shards:05d}")
