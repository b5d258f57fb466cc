"""The sorted table a checkpoint's ``.index`` is (LevelDB's format), and the wire formats inside it.

A table is prefix-compressed data blocks of sorted (key, value) pairs, a metaindex block, an index
block mapping each data block's last key to its (offset, size), and a 48-byte footer ending in a
magic number; every block is followed by a type byte (0: uncompressed) and a masked CRC32C, which
:func:`_read_table` checks. The values are protobuf messages, decoded and encoded here at the wire
level (varints, fixed32/64, length-delimited fields). :class:`CheckpointFormatError`, raised by
every layer of :mod:`prbench.tfbundle`, is defined here, at the bottom layer.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Iterator

from ..errors import PrbenchError

_MAGIC = 0xDB4775248B80FB57
_FOOTER = 48  # two BlockHandles padded to 40 bytes + 8-byte magic
_TRAILER = 5  # 1 byte compression type + 4 bytes masked crc32c
_BLOCK_SIZE = 4096  # LevelDB's target data-block size (TF's writer uses larger ones; readers don't care)
_RESTART_INTERVAL = 16


class CheckpointFormatError(PrbenchError):
    """A checkpoint that cannot be found or read: missing, truncated, corrupt or unsupported."""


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
