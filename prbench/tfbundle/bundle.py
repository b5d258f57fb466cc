"""A V2 checkpoint's tensors: the index entries, reading them checked, and writing a bundle.

:class:`TensorBundle` parses and validates the whole index at construction (the header, every
entry's dtype, shape, shard, offset and size) and reads each tensor as a fresh, writable array in
native byte order after checking that its bytes lie inside the shard and match the stored CRC32C.
:func:`write_bundle` writes the same format (one shard, tensors in key order), for tests and
benchmarks. ``tests/test_tfbundle.py`` reads the authors' released checkpoints (where the shared
data folder holds them) and bundles written here.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from ..errors import UnknownNameError
from ..atomic import atomic_open
from .resolve import _index_of, _shard_path, resolve_checkpoint
from .sstable import (CheckpointFormatError, _build_table, _Corrupt, _crc32c, _enc_field, _mask, _proto_fields,
                      _read_table, _signed64)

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
# reading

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
