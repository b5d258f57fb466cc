"""Read and write TensorFlow V2 checkpoints ("tensor bundles") without TensorFlow.

A V2 checkpoint ``<prefix>`` is ``<prefix>.index``, a LevelDB-style sorted table mapping each
tensor name to a small protobuf (dtype, shape, shard, offset, size, CRC32C), plus data shards
``<prefix>.data-NNNNN-of-MMMMM`` holding the raw little-endian C-order bytes. The authors'
models were released as such checkpoints; reading them here keeps TensorFlow (a huge, often
uninstallable dependency) out of prbench. Every block and every tensor is CRC-checked, and
every problem raises :class:`CheckpointFormatError` naming the file. ``write_bundle`` writes the
same format (one shard), for tests and benchmarks.
"""

from __future__ import annotations

import logging
import math
import os
import re
import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from .errors import PrbenchError, UnknownNameError
from .io import atomic_open

__all__ = ["CheckpointFormatError", "BundleEntry", "TensorBundle", "resolve_checkpoint", "write_bundle"]

log = logging.getLogger("prbench.tfbundle")

_MAGIC = 0xDB4775248B80FB57
_FOOTER = 48  # two BlockHandles padded to 40 bytes + 8-byte magic
_TRAILER = 5  # 1 byte compression type + 4 bytes masked crc32c
_BLOCK_SIZE = 4096  # LevelDB's target data-block size (TF's writer uses larger ones; readers don't care)
_RESTART_INTERVAL = 16
_SHARD_RE = re.compile(r"\.data-(\d{5})-of-(\d{5})$")
_V2_HINT = ("re-save it as a V2 checkpoint with TensorFlow: "
            "tf.compat.v1.train.Saver(write_version=tf.compat.v1.train.SaverDef.V2).save(sess, prefix)")

# TensorFlow DataType enum -> numpy dtype (explicitly little-endian: that is what bundles store).
# None: listed but not readable (strings are varint-length-prefixed, bfloat16 has no numpy type).
_TF_DTYPES: dict[int, np.dtype | None] = {
    1: np.dtype("<f4"), 2: np.dtype("<f8"), 3: np.dtype("<i4"), 4: np.dtype("u1"),
    5: np.dtype("<i2"), 6: np.dtype("i1"), 7: None, 8: np.dtype("<c8"), 9: np.dtype("<i8"),
    10: np.dtype("?"), 14: None, 17: np.dtype("<u2"), 18: np.dtype("<c16"), 19: np.dtype("<f2"),
    22: np.dtype("<u4"), 23: np.dtype("<u8"),
}
_TF_NAMES = {1: "float32", 2: "float64", 3: "int32", 4: "uint8", 5: "int16", 6: "int8", 7: "string",
             8: "complex64", 9: "int64", 10: "bool", 14: "bfloat16", 17: "uint16", 18: "complex128",
             19: "float16", 22: "uint32", 23: "uint64"}
_NP_TO_TF = {dt.newbyteorder("="): code for code, dt in _TF_DTYPES.items() if dt is not None}


class CheckpointFormatError(PrbenchError):
    """A checkpoint that cannot be found or read: missing, truncated, corrupt or unsupported."""


@dataclass(frozen=True)
class BundleEntry:
    """One tensor of a bundle, as its index entry describes it."""

    name: str
    dtype: np.dtype | None  # None: a type prbench cannot read (string, bfloat16, unknown)
    shape: tuple[int, ...]
    shard_id: int
    offset: int
    size: int
    crc32c: int | None  # masked crc32c of the bytes, as stored; None if the entry has none
    tf_dtype: int = 0  # the TensorFlow DataType code, for messages about unreadable types

    @property
    def dtype_name(self) -> str:
        return _TF_NAMES.get(self.tf_dtype, f"DataType {self.tf_dtype}")


# ---------------------------------------------------------------------------------------------
# crc32c and protobuf wire format

def _crc32c(data) -> int:
    import google_crc32c  # lazily: only needed once a file is actually read or written

    return google_crc32c.value(data)


def _mask(crc: int) -> int:
    # LevelDB masks stored CRCs so that a CRC of data containing CRCs is not degenerate
    return ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


class _Corrupt(ValueError):
    """Raised by the low-level decoders; turned into a CheckpointFormatError naming the file."""


def _varint(buf, pos: int, end: int | None = None) -> tuple[int, int]:
    end = len(buf) if end is None else end
    result = shift = 0
    while True:
        if pos >= end:
            raise _Corrupt("truncated varint")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise _Corrupt("varint longer than 10 bytes")


def _signed64(v: int) -> int:
    return v - (1 << 64) if v >= 1 << 63 else v


def _proto_fields(buf) -> Iterator[tuple[int, int, object]]:
    """(field number, wire type, value): an int for wire types 0/1/5, a bytes slice for 2."""
    pos, end = 0, len(buf)
    while pos < end:
        tag, pos = _varint(buf, pos)
        field, wire = tag >> 3, tag & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 1:
            if pos + 8 > end:
                raise _Corrupt("truncated fixed64")
            value = int.from_bytes(buf[pos:pos + 8], "little")
            pos += 8
        elif wire == 2:
            n, pos = _varint(buf, pos)
            if pos + n > end:
                raise _Corrupt("truncated length-delimited field")
            value = bytes(buf[pos:pos + n])
            pos += n
        elif wire == 5:
            if pos + 4 > end:
                raise _Corrupt("truncated fixed32")
            value = int.from_bytes(buf[pos:pos + 4], "little")
            pos += 4
        else:  # groups (3/4) are not used by any of the bundle messages
            raise _Corrupt(f"unsupported protobuf wire type {wire} (field {field})")
        if field == 0:
            raise _Corrupt("protobuf field number 0")
        yield field, wire, value


def _enc_varint(v: int) -> bytes:
    if v < 0:
        v += 1 << 64  # protobuf int64: negative values are 10-byte two's complement
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _enc_field(field: int, wire: int, payload) -> bytes:
    tag = _enc_varint(field << 3 | wire)
    if wire == 0:
        return tag + _enc_varint(payload)
    if wire == 2:
        return tag + _enc_varint(len(payload)) + payload
    if wire == 5:
        return tag + struct.pack("<I", payload)
    raise ValueError(wire)


# ---------------------------------------------------------------------------------------------
# the sorted-table (.index) format

def _read_table(path: Path) -> tuple[list[tuple[bytes, bytes]], dict]:
    """All (key, value) pairs of the table at ``path``, in file order, and facts about its layout."""
    try:
        buf = path.read_bytes()
    except OSError as e:
        raise CheckpointFormatError(f"cannot read checkpoint index {path}: {e.strerror or e}") from e
    n = len(buf)
    not_index = (f"{path} is not a TensorFlow checkpoint index", "pass the .index file (or the prefix) of "
                 "a checkpoint written by tf.train.Saver; the file may also be truncated or overwritten")
    if n < _FOOTER:
        raise CheckpointFormatError(f"{not_index[0]}: it is {n} bytes, shorter than the "
                                    f"{_FOOTER}-byte table footer", not_index[1])
    if int.from_bytes(buf[n - 8:], "little") != _MAGIC:
        raise CheckpointFormatError(f"{not_index[0]}: the table magic number at its end is missing",
                                    not_index[1])
    corrupt_hint = "the file is damaged; copy the checkpoint again from its source"
    try:
        meta_off, p = _varint(buf, n - _FOOTER, n - 8)
        meta_size, p = _varint(buf, p, n - 8)
        index_off, p = _varint(buf, p, n - 8)
        index_size, p = _varint(buf, p, n - 8)
    except _Corrupt as e:
        raise CheckpointFormatError(f"corrupt checkpoint index {path}: bad footer ({e})", corrupt_hint) from e
    info = {"file_size": n, "compression": set(), "data_block_sizes": [], "index_block_size": index_size,
            "metaindex_block_size": meta_size, "restart_intervals": set()}

    def block(off: int, size: int, what: str) -> memoryview:
        if off + size + _TRAILER > n - _FOOTER:
            raise CheckpointFormatError(
                f"corrupt checkpoint index {path}: the {what} at offset {off} ({size} bytes) runs past "
                f"the end of the table ({n} bytes)", corrupt_hint)
        ctype = buf[off + size]
        info["compression"].add(ctype)
        if ctype != 0:
            kind = {1: "Snappy", 2: "Zlib", 3: "LZ4", 4: "Zstd"}.get(ctype, "an unknown method")
            raise CheckpointFormatError(
                f"checkpoint index {path}: the {what} at offset {off} is compressed (type {ctype}, {kind}); "
                "TensorFlow bundles are never compressed, so the file is corrupt or not a checkpoint index",
                corrupt_hint)
        stored = int.from_bytes(buf[off + size + 1:off + size + 5], "little")
        # the CRC covers the block contents and the type byte, which follow each other in the file
        actual = _mask(_crc32c(memoryview(buf)[off:off + size + 1]))
        if stored != actual:
            raise CheckpointFormatError(
                f"corrupt checkpoint index {path}: the {what} at offset {off} fails its CRC32C check "
                f"(stored {stored:#010x}, computed {actual:#010x})", corrupt_hint)
        return memoryview(buf)[off:off + size]

    def entries(data: memoryview, what: str, off: int) -> list[tuple[bytes, bytes]]:
        try:
            out, interval = _block_entries(data)
        except _Corrupt as e:
            raise CheckpointFormatError(f"corrupt checkpoint index {path}: {what} at offset {off}: {e}",
                                        corrupt_hint) from e
        if interval is not None and what == "data block":
            info["restart_intervals"].add(interval)
        return out

    block(meta_off, meta_size, "metaindex block")  # checked, not used: bundles have no filters
    out: list[tuple[bytes, bytes]] = []
    for _sep, handle in entries(block(index_off, index_size, "index block"), "index block", index_off):
        try:
            off, p = _varint(handle, 0)
            size, _ = _varint(handle, p)
        except _Corrupt as e:
            raise CheckpointFormatError(f"corrupt checkpoint index {path}: bad block handle ({e})",
                                        corrupt_hint) from e
        info["data_block_sizes"].append(size)
        out.extend(entries(block(off, size, "data block"), "data block", off))
    return out, info


def _block_entries(data: memoryview) -> tuple[list[tuple[bytes, bytes]], int | None]:
    """A block's (key, value) pairs, and its restart interval (None with fewer than two restarts)."""
    size = len(data)
    if size < 4:
        raise _Corrupt("block shorter than its restart count")
    num_restarts = int.from_bytes(data[size - 4:], "little")
    limit = size - 4 - 4 * num_restarts
    if num_restarts < 1 or limit < 0:
        raise _Corrupt(f"bad restart count {num_restarts}")
    out, key, pos, starts = [], b"", 0, {}
    while pos < limit:
        starts[pos] = len(out)
        shared, pos = _varint(data, pos, limit)
        unshared, pos = _varint(data, pos, limit)
        vlen, pos = _varint(data, pos, limit)
        if shared > len(key) or pos + unshared + vlen > limit:
            raise _Corrupt("entry runs past the end of the block")
        key = key[:shared] + bytes(data[pos:pos + unshared])
        pos += unshared
        out.append((key, bytes(data[pos:pos + vlen])))
        pos += vlen
    # restart points are only needed for seeking; record their spacing to describe the file
    at = [starts.get(int.from_bytes(data[limit + 4 * i:limit + 4 * i + 4], "little"), -1)
          for i in range(num_restarts)]
    if out and -1 in at:
        raise _Corrupt("a restart point does not start an entry")
    return out, (max(b - a for a, b in zip(at, at[1:])) if out and len(at) > 1 else None)


class _BlockBuilder:
    """Prefix-compressed entries with a full key every ``interval`` entries (a restart point)."""

    def __init__(self, interval: int):
        self.interval, self.buf, self.restarts, self.count, self.last = interval, bytearray(), [0], 0, b""

    def add(self, key: bytes, value: bytes) -> None:
        shared = 0
        if self.count % self.interval == 0:
            if self.count:
                self.restarts.append(len(self.buf))
        else:
            limit = min(len(key), len(self.last))
            while shared < limit and key[shared] == self.last[shared]:
                shared += 1
        self.buf += _enc_varint(shared) + _enc_varint(len(key) - shared) + _enc_varint(len(value))
        self.buf += key[shared:] + value
        self.count += 1
        self.last = key

    def size(self) -> int:
        return len(self.buf) + 4 * len(self.restarts) + 4

    def finish(self) -> bytes:
        return bytes(self.buf) + b"".join(struct.pack("<I", r) for r in self.restarts) \
            + struct.pack("<I", len(self.restarts))


def _build_table(items: list[tuple[bytes, bytes]]) -> bytes:
    """A table of ``items`` (already sorted by key): data blocks, empty metaindex, index, footer."""
    out = bytearray()

    def emit(contents: bytes) -> bytes:
        handle = _enc_varint(len(out)) + _enc_varint(len(contents))
        out.extend(contents + b"\x00" + struct.pack("<I", _mask(_crc32c(contents + b"\x00"))))
        return handle

    index = _BlockBuilder(1)  # index blocks restart at every entry, as LevelDB's do
    block = _BlockBuilder(_RESTART_INTERVAL)
    for key, value in items:
        block.add(key, value)
        if block.size() >= _BLOCK_SIZE:
            # the block's last key is a valid separator: >= its keys and < the next block's
            index.add(block.last, emit(block.finish()))
            block = _BlockBuilder(_RESTART_INTERVAL)
    if block.count or not index.count:
        index.add(block.last, emit(block.finish()))
    meta = emit(_BlockBuilder(1).finish())
    idx = emit(index.finish())
    footer = (meta + idx).ljust(_FOOTER - 8, b"\x00") + struct.pack("<Q", _MAGIC)
    return bytes(out + footer)


# ---------------------------------------------------------------------------------------------
# path resolution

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


# ---------------------------------------------------------------------------------------------
# reading

def _shard_path(prefix: Path, shard: int, num_shards: int) -> Path:
    return prefix.with_name(f"{prefix.name}.data-{shard:05d}-of-{num_shards:05d}")


class TensorBundle:
    """A V2 checkpoint, with its index parsed and validated at construction.

    ``read`` returns a fresh, writable array in native byte order, after checking that the bytes
    lie inside the shard and match the stored CRC32C.
    """

    def __init__(self, path: str | os.PathLike):
        self.prefix: Path = resolve_checkpoint(path)
        self.index_path: Path = _index_of(self.prefix)
        items, self.index_info = _read_table(self.index_path)
        header = None
        self.entries: dict[str, BundleEntry] = {}
        for key, value in items:
            if key == b"":
                header = value
                continue
            name = key.decode("utf-8", "surrogateescape")
            if name in self.entries:
                raise CheckpointFormatError(f"corrupt checkpoint index {self.index_path}: tensor {name!r} "
                                            "is listed twice")
            self.entries[name] = self._parse_entry(name, value)
        if header is None:
            raise CheckpointFormatError(
                f"{self.index_path} is not a TensorFlow V2 checkpoint index: it has no bundle header entry",
                "pass the .index file of a checkpoint written by tf.train.Saver (V2)")
        self.num_shards, self.header_version = self._parse_header(header)
        for e in self.entries.values():
            if not 0 <= e.shard_id < self.num_shards:
                raise CheckpointFormatError(
                    f"corrupt checkpoint index {self.index_path}: tensor {e.name!r} is in shard {e.shard_id}, "
                    f"but the header says there are {self.num_shards} shard(s)")
        for s in self.shard_paths():
            if not s.is_file():
                raise CheckpointFormatError(
                    f"checkpoint {self.prefix} is missing its data shard {s} (the index says it has "
                    f"{self.num_shards} shard(s))",
                    "copy every .data-NNNNN-of-NNNNN file along with the .index file")

    # -- parsing -------------------------------------------------------------------------------

    def _bad(self, what: str) -> CheckpointFormatError:
        return CheckpointFormatError(f"corrupt checkpoint index {self.index_path}: {what}",
                                     "the file is damaged; copy the checkpoint again from its source")

    def _parse_header(self, value: bytes) -> tuple[int, dict]:
        num_shards, endianness, version = 0, 0, {}
        try:
            for field, wire, v in _proto_fields(value):
                if field == 1 and wire == 0:
                    num_shards = _signed64(v)
                elif field == 2 and wire == 0:
                    endianness = v
                elif field == 3 and wire == 2:
                    for f2, w2, v2 in _proto_fields(v):
                        if w2 == 0:
                            version[{1: "producer", 2: "min_consumer"}.get(f2, f"field{f2}")] = v2
        except _Corrupt as e:
            raise self._bad(f"bad bundle header ({e})") from e
        if endianness != 0:
            raise CheckpointFormatError(
                f"checkpoint {self.index_path} was written on a big-endian machine; prbench reads "
                "little-endian checkpoints only", "re-save it with TensorFlow on a little-endian (x86/ARM) machine")
        if num_shards < 1:
            raise self._bad(f"the bundle header gives {num_shards} data shards")
        return num_shards, version

    def _parse_entry(self, name: str, value: bytes) -> BundleEntry:
        tf_dtype = shard_id = offset = size = 0
        crc, dims, unknown_rank, n_slices = None, [], False, 0
        try:
            for field, wire, v in _proto_fields(value):
                if field == 1 and wire == 0:
                    tf_dtype = v
                elif field == 2 and wire == 2:
                    for f2, w2, v2 in _proto_fields(v):
                        if f2 == 2 and w2 == 2:
                            dim = 0  # proto3 omits a zero size
                            for f3, w3, v3 in _proto_fields(v2):
                                if f3 == 1 and w3 == 0:
                                    dim = _signed64(v3)
                            dims.append(dim)
                        elif f2 == 3 and w2 == 0:
                            unknown_rank = bool(v2)
                elif field == 3 and wire == 0:
                    shard_id = _signed64(v)
                elif field == 4 and wire == 0:
                    offset = _signed64(v)
                elif field == 5 and wire == 0:
                    size = _signed64(v)
                elif field == 6 and wire == 5:
                    crc = v
                elif field == 7 and wire == 2:
                    n_slices += 1
        except _Corrupt as e:
            raise self._bad(f"bad entry for tensor {name!r} ({e})") from e
        if n_slices:
            raise CheckpointFormatError(
                f"checkpoint {self.index_path}: tensor {name!r} is a partitioned variable saved in "
                f"{n_slices} slices; prbench does not read partitioned variables",
                "re-save the checkpoint with the variable unpartitioned (no partitioner= when creating it)")
        if unknown_rank or any(d < 0 for d in dims):
            raise self._bad(f"tensor {name!r} has an unknown shape")
        if offset < 0 or size < 0:
            raise self._bad(f"tensor {name!r} has a negative offset or size")
        dtype = _TF_DTYPES.get(tf_dtype)
        shape = tuple(dims)
        if dtype is not None and size != math.prod(shape) * dtype.itemsize:
            raise self._bad(f"tensor {name!r} of shape {list(shape)} and dtype {dtype.name} should take "
                            f"{math.prod(shape) * dtype.itemsize} bytes, but its entry says {size}")
        return BundleEntry(name, dtype, shape, shard_id, offset, size, crc, tf_dtype)

    # -- the mapping API -----------------------------------------------------------------------

    def shard_paths(self) -> list[Path]:
        return [_shard_path(self.prefix, i, self.num_shards) for i in range(self.num_shards)]

    def files(self) -> list[Path]:
        """The files the tensors come from: the .index and every data shard."""
        return [self.index_path, *self.shard_paths()]

    def keys(self):
        return self.entries.keys()

    def __iter__(self) -> Iterator[str]:
        return iter(self.entries)

    def __contains__(self, name: object) -> bool:
        return name in self.entries

    def __len__(self) -> int:
        return len(self.entries)

    def __repr__(self) -> str:
        return f"TensorBundle({str(self.prefix)!r}, {len(self)} tensors, {self.num_shards} shard(s))"

    def _entry(self, name: str) -> BundleEntry:
        try:
            return self.entries[name]
        except KeyError:
            raise UnknownNameError("tensor", name, self.entries, where=f"in checkpoint {self.prefix}") from None

    def read(self, name: str) -> np.ndarray:
        """Tensor ``name`` as a new writable array (native byte order), verified against its CRC."""
        e = self._entry(name)
        with self._open_shard(e.shard_id) as f:
            return self._read_from(e, f)

    def read_all(self) -> dict[str, np.ndarray]:
        """Every tensor, in index order; each shard is opened once and read front to back."""
        out: dict[str, np.ndarray] = {}
        for shard in range(self.num_shards):
            todo = sorted((e for e in self.entries.values() if e.shard_id == shard), key=lambda e: e.offset)
            if todo:
                with self._open_shard(shard) as f:
                    # report a short shard as a whole, before reading anything
                    have = os.fstat(f.fileno()).st_size
                    need = max(e.offset + e.size for e in todo)
                    cut = [e.name for e in todo if e.offset + e.size > have]
                    if cut:
                        raise CheckpointFormatError(
                            f"data shard {f.name} is truncated: it is {have} bytes, but the index needs "
                            f"{need} bytes; {len(cut)} tensor(s) "
                            f"are cut off, first {cut[0]!r}",
                            "the copy is incomplete; copy the checkpoint again from its source")
                    for e in todo:
                        out[e.name] = self._read_from(e, f)
        return {name: out[name] for name in self.entries}

    def _open_shard(self, shard: int):
        path = _shard_path(self.prefix, shard, self.num_shards)
        try:
            return open(path, "rb")
        except OSError as err:
            raise CheckpointFormatError(f"cannot open data shard {path} of checkpoint {self.prefix}: "
                                        f"{err.strerror or err}") from err

    def _read_from(self, e: BundleEntry, f) -> np.ndarray:
        path = Path(f.name)
        if e.dtype is None:
            why = {7: "string tensors are not supported",
                   14: "bfloat16 has no numpy type"}.get(e.tf_dtype, "this dtype is not supported")
            raise CheckpointFormatError(
                f"checkpoint {self.prefix}: cannot read tensor {e.name!r} of dtype {e.dtype_name}: {why}",
                "model weights are numeric; if this tensor is needed, cast it to float32 in TensorFlow and re-save")
        shard_size = os.fstat(f.fileno()).st_size
        need = e.offset + e.size
        if need > shard_size:
            raise CheckpointFormatError(
                f"data shard {path} is truncated: it is {shard_size} bytes, but tensor {e.name!r} needs "
                f"bytes up to {need}", "the copy is incomplete; copy the checkpoint again from its source")
        buf = bytearray(e.size)
        f.seek(e.offset)
        if f.readinto(buf) != e.size:  # the file shrank after fstat
            raise CheckpointFormatError(f"data shard {path} is truncated: short read of tensor {e.name!r}",
                                        "the copy is incomplete; copy the checkpoint again from its source")
        if e.crc32c is not None:
            actual = _mask(_crc32c(buf))
            if actual != e.crc32c:
                raise CheckpointFormatError(
                    f"data shard {path}: tensor {e.name!r} (bytes {e.offset}..{need}) fails its CRC32C check "
                    f"(stored {e.crc32c:#010x}, computed {actual:#010x}); the file is corrupt",
                    "copy the checkpoint again from its source")
        arr = np.frombuffer(buf, dtype=e.dtype).reshape(e.shape)
        if e.dtype.byteorder == "<" and sys.byteorder != "little":
            arr = arr.astype(e.dtype.newbyteorder("="))
        return arr


# ---------------------------------------------------------------------------------------------
# writing

def _quote(s: str) -> str:
    out = []
    for b in s.encode("utf-8", "surrogateescape"):
        c = chr(b)
        if c in '"\\':
            out.append("\\" + c)
        elif 32 <= b < 127:
            out.append(c)
        else:
            out.append(f"\\{b:03o}")
    return '"' + "".join(out) + '"'


def write_bundle(prefix: str | os.PathLike, tensors: Mapping[str, np.ndarray], *,
                 checkpoint_file: bool = True) -> Path:
    """Write ``tensors`` as a one-shard V2 checkpoint at ``prefix``; returns the prefix.

    Writes ``<prefix>.data-00000-of-00001`` then ``<prefix>.index`` (each atomically), and with
    ``checkpoint_file`` a ``checkpoint`` state file beside them naming the prefix's file name.
    """
    prefix = Path(os.fspath(prefix)).expanduser()
    if prefix.is_dir():
        raise CheckpointFormatError(f"cannot write checkpoint {prefix}: it is a folder",
                                    "pass a prefix inside it, e.g. <folder>/model.ckpt")
    arrays: list[tuple[bytes, np.ndarray, int]] = []
    for name, value in tensors.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"tensor names must be non-empty strings, got {name!r}")
        arr = np.asarray(value)
        code = _NP_TO_TF.get(arr.dtype.newbyteorder("="))
        if code is None:
            raise TypeError(f"tensor {name!r}: dtype {arr.dtype} cannot be written to a checkpoint")
        arr = np.asarray(arr, dtype=_TF_DTYPES[code], order="C")  # little-endian, C order, keeps 0-d
        arrays.append((name.encode("utf-8", "surrogateescape"), arr, code))
    arrays.sort(key=lambda t: t[0])  # the table is sorted bytewise; data follow the same order
    items = [(b"", _enc_field(1, 0, 1) + _enc_field(3, 2, _enc_field(1, 0, 1)))]  # 1 shard, LE, producer 1
    data_path = _shard_path(prefix, 0, 1)
    offset = 0
    with atomic_open(data_path, "wb") as f:
        for key, arr, code in arrays:
            raw = memoryview(arr).cast("B") if arr.size else b""
            shape = b"".join(_enc_field(2, 2, _enc_field(1, 0, d) if d else b"") for d in arr.shape)
            entry = _enc_field(1, 0, code) + _enc_field(2, 2, shape)
            if offset:
                entry += _enc_field(4, 0, offset)
            if arr.nbytes:
                entry += _enc_field(5, 0, arr.nbytes)
            entry += _enc_field(6, 5, _mask(_crc32c(raw)))
            f.write(raw)
            offset += arr.nbytes
            items.append((key, entry))
    with atomic_open(_index_of(prefix), "wb") as f:
        f.write(_build_table(items))
    if checkpoint_file:
        q = _quote(prefix.name)
        with atomic_open(prefix.parent / "checkpoint", "w") as f:
            f.write(f"model_checkpoint_path: {q}\nall_model_checkpoint_paths: {q}\n")
    return prefix
