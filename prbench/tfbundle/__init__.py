"""Read and write TensorFlow V2 checkpoints ("tensor bundles") without TensorFlow.

A V2 checkpoint ``<prefix>`` is ``<prefix>.index``, a LevelDB-style sorted table mapping each
tensor name to a small protobuf (dtype, shape, shard, offset, size, CRC32C), plus data shards
``<prefix>.data-NNNNN-of-MMMMM`` holding the raw little-endian C-order bytes. The authors'
models were released as such checkpoints; reading them here keeps TensorFlow (a huge, often
uninstallable dependency) out of prbench. Every block and every tensor is CRC-checked, and
every problem raises :class:`CheckpointFormatError` naming the file. ``write_bundle`` writes the
same format (one shard), for tests and benchmarks. By layer: :mod:`.sstable` (the table and the
protobuf wire format), :mod:`.resolve` (which checkpoint a path names), :mod:`.bundle` (tensors).
"""

from .bundle import BundleEntry, TensorBundle, write_bundle
from .resolve import resolve_checkpoint
from .sstable import CheckpointFormatError

__all__ = ["CheckpointFormatError", "BundleEntry", "TensorBundle", "resolve_checkpoint", "write_bundle"]
