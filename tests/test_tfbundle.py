"""TensorFlow V2 checkpoint reading and writing (prbench.tfbundle), against the authors' real
checkpoints where the shared data folder is present, and against bundles written here."""

import ast
import logging
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from prbench.errors import PrbenchError
from prbench.tfbundle import (BundleEntry, CheckpointFormatError, TensorBundle, resolve_checkpoint,
                              write_bundle)
from prbench.tfbundle import sstable
from shared_data import missing_reason, shared_data

MODELS = ["pn_vlad", "soe", "pcan"]


GRAPHS = shared_data("original-graphs", *(f"{m}/model.ckpt.index" for m in MODELS))
needs_graphs = pytest.mark.skipif(GRAPHS is None, reason=missing_reason("original-graphs", "the authors' checkpoints"))


def variables(model: str) -> dict[str, tuple[tuple[int, ...], str]]:
    out = {}
    for line in (GRAPHS / model / "variables.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        name, shape, dtype = line.split("\t")[:3]
        out[name] = (tuple(ast.literal_eval(shape)), dtype)
    return out


def copy_fixture(model: str, dest: Path) -> Path:
    """The checkpoint files of ``model`` in ``dest`` (writable copies: the originals are read-only)."""
    dest.mkdir(parents=True, exist_ok=True)
    for f in (GRAPHS / model).iterdir():
        if f.name.startswith("model.ckpt") or f.name == "checkpoint":
            shutil.copyfile(f, dest / f.name)
    return dest / "model.ckpt"


def data_file(prefix: Path) -> Path:
    return prefix.with_name(prefix.name + ".data-00000-of-00001")


def index_file(prefix: Path) -> Path:
    return prefix.with_name(prefix.name + ".index")


def flip(path: Path, offset: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0x40
    path.write_bytes(bytes(raw))


# ---------------------------------------------------------------------------------------------
# the authors' checkpoints

@needs_graphs
@pytest.mark.parametrize("model", MODELS)
def test_fixture_matches_variables_txt(model):
    bundle = TensorBundle(GRAPHS / model)
    expected = variables(model)
    assert list(bundle.keys()) == sorted(expected, key=lambda n: n.encode())  # index order = bytewise order
    assert len(bundle) == len(expected) and bundle.num_shards == 1
    for name, (shape, dtype) in expected.items():
        e = bundle.entries[name]
        assert isinstance(e, BundleEntry) and name in bundle
        assert (e.shape, e.dtype.name) == (shape, dtype), name
    arrays = bundle.read_all()
    assert list(arrays) == list(bundle.keys())
    for name, (shape, dtype) in expected.items():
        a = arrays[name]
        assert a.shape == shape and a.dtype == np.dtype(dtype) and a.flags.writeable
        assert np.isfinite(a).all(), name
    assert arrays["Variable"].shape == () and arrays["Variable"] == 0
    some = next(n for n in bundle.keys() if n.endswith("weights"))
    np.testing.assert_array_equal(bundle.read(some), arrays[some])
    assert bundle.files() == [GRAPHS / model / "model.ckpt.index", GRAPHS / model / "model.ckpt.data-00000-of-00001"]


@needs_graphs
def test_every_way_of_naming_a_fixture_resolves_to_its_prefix():
    folder = GRAPHS / "pn_vlad"
    prefix = folder / "model.ckpt"
    for p in [folder, prefix, folder / "model.ckpt.index", folder / "model.ckpt.data-00000-of-00001",
              folder / "model.ckpt.meta", str(prefix)]:
        assert resolve_checkpoint(p) == prefix, p


@needs_graphs
@pytest.mark.parametrize("model", MODELS)
def test_rewriting_a_fixture_round_trips(model, tmp_path):
    original = TensorBundle(GRAPHS / model)
    arrays = original.read_all()
    out = write_bundle(tmp_path / "model.ckpt", arrays)
    again = TensorBundle(out).read_all()
    assert list(again) == list(arrays)
    for name in arrays:
        assert (again[name].dtype, again[name].shape) == (arrays[name].dtype, arrays[name].shape)
        np.testing.assert_array_equal(again[name], arrays[name])
    # TensorFlow stores tensors in sorted order with no padding, so the data shard is identical
    assert data_file(out).read_bytes() == data_file(original.prefix).read_bytes()


# ---------------------------------------------------------------------------------------------
# bundles written here

def random_tensors(rng) -> dict[str, np.ndarray]:
    t = {
        "scalar/f32": np.float32(rng.normal()),
        "scalar/i32": np.array(7, dtype=np.int32),
        "conv/weights": rng.normal(size=(1, 3, 1, 64)).astype(np.float32),
        "big/float32": rng.normal(size=(64, 65)).astype(np.float32),  # 16 KB
        "ids": rng.integers(-2**40, 2**40, size=(5, 3)).astype(np.int64),
        "f64": rng.normal(size=(4,)),
        "i32": rng.integers(-1000, 1000, size=(2, 3, 4)).astype(np.int32),
        "empty": np.zeros((0, 3), np.float32),
        "mask": rng.random(10) > 0.5,
        "bytes": rng.integers(0, 255, 9).astype(np.uint8),
        "half": rng.normal(size=3).astype(np.float16),
        "big_endian": np.arange(6, dtype=">i4").reshape(2, 3),
        "fortran": np.asfortranarray(rng.normal(size=(3, 5)).astype(np.float32)),
    }
    # ~150 long names: enough index entries for several ~4 KB table blocks
    for i in range(150):
        t[f"net/layer{i:03d}/a_rather_long_scope_name/weights"] = rng.normal(size=(i % 4 + 1,)).astype(np.float32)
    return t


def test_roundtrip(tmp_path):
    tensors = random_tensors(np.random.default_rng(0))
    prefix = write_bundle(tmp_path / "run" / "model.ckpt", tensors)
    assert prefix == tmp_path / "run" / "model.ckpt"
    assert sorted(p.name for p in prefix.parent.iterdir()) == [
        "checkpoint", "model.ckpt.data-00000-of-00001", "model.ckpt.index"]
    bundle = TensorBundle(prefix.parent)  # via the checkpoint state file
    assert bundle.prefix == prefix
    assert list(bundle.keys()) == sorted(tensors)
    info = bundle.index_info
    assert len(info["data_block_sizes"]) > 1 and max(info["data_block_sizes"]) < 4096 + 200
    assert info["compression"] == {0} and info["restart_intervals"] == {16}
    back = bundle.read_all()
    for name, value in tensors.items():
        value = np.asarray(value)
        assert back[name].shape == value.shape, name
        assert back[name].dtype == value.dtype.newbyteorder("="), name
        np.testing.assert_array_equal(back[name], value)
        np.testing.assert_array_equal(bundle.read(name), value)
    assert bundle.read("scalar/i32") == 7


def test_writer_checkpoint_file_escapes_and_option(tmp_path):
    name = 'we"ird\\name é.ckpt'
    prefix = write_bundle(tmp_path / name, {"x": np.ones(2, np.float32)})
    assert resolve_checkpoint(tmp_path) == prefix
    write_bundle(tmp_path / "other" / "m.ckpt", {"x": np.ones(2)}, checkpoint_file=False)
    assert not (tmp_path / "other" / "checkpoint").exists()
    assert resolve_checkpoint(tmp_path / "other") == tmp_path / "other" / "m.ckpt"  # the only .index
    with pytest.raises(TypeError):
        write_bundle(tmp_path / "bad.ckpt", {"s": np.array(["a"])})
    with pytest.raises(ValueError):
        write_bundle(tmp_path / "bad.ckpt", {"": np.ones(1)})


def test_empty_bundle(tmp_path):
    bundle = TensorBundle(write_bundle(tmp_path / "m.ckpt", {}))
    assert len(bundle) == 0 and bundle.read_all() == {}


def test_unknown_tensor_name(tmp_path):
    bundle = TensorBundle(write_bundle(tmp_path / "m.ckpt", {"conv/weights": np.ones(2)}))
    with pytest.raises(KeyError, match="conv/weights"):
        bundle.read("conv/weight")


# ---------------------------------------------------------------------------------------------
# errors

@pytest.fixture
def ckpt(tmp_path):
    """A writable checkpoint: a copy of a real one when present, else one written here."""
    if GRAPHS is not None:
        return copy_fixture("soe", tmp_path / "ckpt")
    return write_bundle(tmp_path / "ckpt" / "model.ckpt", random_tensors(np.random.default_rng(1)))


def test_truncated_data(ckpt):
    data = data_file(ckpt)
    size = data.stat().st_size
    os.truncate(data, size - 100)
    bundle = TensorBundle(ckpt)  # the index is fine; the missing bytes show on read
    with pytest.raises(CheckpointFormatError, match="truncated") as e:
        bundle.read_all()
    assert str(data) in str(e.value) and f"{size - 100} bytes" in str(e.value) and f"{size} bytes" in str(e.value)
    assert e.value.exit_code == 2 and e.value.hint
    last = max(bundle.entries.values(), key=lambda e: e.offset + e.size)
    with pytest.raises(CheckpointFormatError, match="truncated") as e:
        bundle.read(last.name)
    assert str(data) in str(e.value) and last.name in str(e.value)
    bundle.read(min(bundle.entries.values(), key=lambda e: e.offset).name)  # what is there still reads


def test_flipped_tensor_byte_fails_crc(ckpt):
    bundle = TensorBundle(ckpt)
    victim = max(bundle.entries.values(), key=lambda e: e.size)
    flip(data_file(ckpt), victim.offset + victim.size // 2)
    with pytest.raises(CheckpointFormatError, match="CRC32C") as e:
        bundle.read(victim.name)
    assert str(data_file(ckpt)) in str(e.value) and victim.name in str(e.value)
    other = next(n for n in bundle.keys() if n != victim.name)
    bundle.read(other)  # the rest is still readable


def test_flipped_index_byte_fails_crc(ckpt):
    flip(index_file(ckpt), 60)
    with pytest.raises(CheckpointFormatError, match="CRC32C") as e:
        TensorBundle(ckpt)
    assert str(index_file(ckpt)) in str(e.value)


@pytest.mark.parametrize("content", [b"", b"short", b"\x00" * 100, b"x" * 48])
def test_not_an_index(ckpt, content):
    index_file(ckpt).write_bytes(content)
    with pytest.raises(CheckpointFormatError, match="not a TensorFlow checkpoint index") as e:
        TensorBundle(ckpt)
    assert str(index_file(ckpt)) in str(e.value)


def test_truncated_index(ckpt):
    raw = index_file(ckpt).read_bytes()
    index_file(ckpt).write_bytes(raw[:20] + raw[-48:])  # footer intact, blocks gone
    with pytest.raises(CheckpointFormatError, match="corrupt checkpoint index") as e:
        TensorBundle(ckpt)
    assert str(index_file(ckpt)) in str(e.value)


def test_missing_shard(ckpt):
    data_file(ckpt).unlink()
    with pytest.raises(CheckpointFormatError, match="missing") as e:
        TensorBundle(ckpt)
    assert str(data_file(ckpt)) in str(e.value)


def test_data_file_without_index(ckpt):
    index_file(ckpt).unlink()
    with pytest.raises(CheckpointFormatError, match="index") as e:
        TensorBundle(data_file(ckpt))
    assert str(index_file(ckpt)) in str(e.value)


def test_v1_checkpoint(tmp_path):
    # a V1 checkpoint is one sorted-table file at the prefix, with no .index beside it
    v1 = tmp_path / "model.ckpt-1000"
    v1.write_bytes(sstable._build_table([(b"conv/weights", b"\x08\x01")]))
    with pytest.raises(CheckpointFormatError) as e:
        TensorBundle(v1)
    msg = str(e.value)
    assert "V1" in msg and "V2" in msg and str(v1) in msg and "SaverDef.V2" in msg
    junk = tmp_path / "weights.bin"
    junk.write_bytes(b"not a table")
    with pytest.raises(CheckpointFormatError) as e:
        resolve_checkpoint(junk)
    assert "V1" in str(e.value) and "V2" in str(e.value) and str(junk) in str(e.value)


def test_foreign_absolute_path_falls_back_beside_the_state_file(ckpt, caplog, monkeypatch):
    monkeypatch.setattr(logging.getLogger("prbench"), "propagate", True)  # in case the CLI turned it off
    (ckpt.parent / "checkpoint").write_text('model_checkpoint_path: "/home/someone/log/model.ckpt"\n'
                                            'all_model_checkpoint_paths: "/home/someone/log/model.ckpt"\n')
    with caplog.at_level(logging.WARNING, logger="prbench.tfbundle"):
        bundle = TensorBundle(ckpt.parent)
    assert bundle.prefix == ckpt
    warnings = [r.getMessage() for r in caplog.records if r.name == "prbench.tfbundle"]
    assert len(warnings) == 1 and "/home/someone/log/model.ckpt" in warnings[0] and str(ckpt) in warnings[0]


def test_relative_path_in_state_file(ckpt):
    (ckpt.parent / "checkpoint").write_text('model_checkpoint_path: "./model.ckpt"\n')
    assert resolve_checkpoint(ckpt.parent) == ckpt.parent / "." / "model.ckpt"


def test_foreign_path_and_nothing_beside(tmp_path):
    (tmp_path / "checkpoint").write_text('model_checkpoint_path: "/home/someone/log/model.ckpt"\n')
    with pytest.raises(CheckpointFormatError) as e:
        resolve_checkpoint(tmp_path)
    msg = str(e.value)
    assert "/home/someone/log/model.ckpt.index" in msg and str(tmp_path / "model.ckpt.index") in msg
    assert str(tmp_path / "checkpoint") in msg


def test_state_file_without_path(tmp_path):
    (tmp_path / "checkpoint").write_text("# nothing here\n")
    with pytest.raises(CheckpointFormatError, match="model_checkpoint_path"):
        resolve_checkpoint(tmp_path)


def test_folder_with_two_checkpoints_and_no_state_file(tmp_path):
    a = write_bundle(tmp_path / "a.ckpt", {"x": np.ones(1)}, checkpoint_file=False)
    b = write_bundle(tmp_path / "b.ckpt", {"x": np.ones(1)}, checkpoint_file=False)
    with pytest.raises(CheckpointFormatError) as e:
        resolve_checkpoint(tmp_path)
    assert str(index_file(a)) in str(e.value) and str(index_file(b)) in str(e.value)


def test_empty_folder(tmp_path):
    with pytest.raises(CheckpointFormatError, match="no TensorFlow checkpoint") as e:
        resolve_checkpoint(tmp_path)
    assert str(tmp_path) in str(e.value)


def test_missing_path(tmp_path):
    missing = tmp_path / "nope" / "model.ckpt"
    with pytest.raises(CheckpointFormatError, match="does not exist") as e:
        TensorBundle(missing)
    assert str(missing) in str(e.value)
    assert isinstance(e.value, PrbenchError)


# -- hand-made indexes for what TensorFlow could write but the authors' checkpoints do not contain

def _entry(dtype: int, shape: tuple[int, ...], offset: int = 0, size: int = 0, extra: bytes = b"") -> bytes:
    f = sstable._enc_field
    dims = b"".join(f(2, 2, f(1, 0, d)) for d in shape)
    return f(1, 0, dtype) + f(2, 2, dims) + f(4, 0, offset) + f(5, 0, size) + extra


def _make(tmp_path: Path, items, header: bytes | None = None) -> Path:
    prefix = tmp_path / "hand.ckpt"
    header = sstable._enc_field(1, 0, 1) if header is None else header
    index_file(prefix).write_bytes(sstable._build_table([(b"", header), *items]))
    data_file(prefix).write_bytes(b"\x00" * 64)
    return prefix


def test_string_tensor_is_listed_but_not_read(tmp_path):
    prefix = _make(tmp_path, [(b"names", _entry(7, (2,), 0, 10)), (b"w", _entry(1, (2,), 0, 8))])
    bundle = TensorBundle(prefix)
    assert bundle.entries["names"].dtype is None and bundle.entries["names"].shape == (2,)
    np.testing.assert_array_equal(bundle.read("w"), np.zeros(2, np.float32))  # no crc stored: not checked
    with pytest.raises(CheckpointFormatError, match="string"):
        bundle.read("names")
    with pytest.raises(CheckpointFormatError, match="string"):
        bundle.read_all()


def test_partitioned_variable_is_refused(tmp_path):
    prefix = _make(tmp_path, [(b"emb", _entry(1, (4,), extra=sstable._enc_field(7, 2, b"")))])
    with pytest.raises(CheckpointFormatError, match="partitioned") as e:
        TensorBundle(prefix)
    assert "emb" in str(e.value)


def test_big_endian_is_refused(tmp_path):
    prefix = _make(tmp_path, [], header=sstable._enc_field(1, 0, 1) + sstable._enc_field(2, 0, 1))
    with pytest.raises(CheckpointFormatError, match="big-endian"):
        TensorBundle(prefix)


def test_size_mismatch_and_bad_shard(tmp_path):
    with pytest.raises(CheckpointFormatError, match="should take 12 bytes"):
        TensorBundle(_make(tmp_path, [(b"w", _entry(1, (3,), 0, 8))]))
    with pytest.raises(CheckpointFormatError, match="shard 3"):
        TensorBundle(_make(tmp_path, [(b"w", _entry(1, (2,), 0, 8, sstable._enc_field(3, 0, 3)))]))


def test_no_header_entry(tmp_path):
    prefix = tmp_path / "m.ckpt"
    index_file(prefix).write_bytes(sstable._build_table([(b"w", _entry(1, (2,), 0, 8))]))
    with pytest.raises(CheckpointFormatError, match="no bundle header"):
        TensorBundle(prefix)


def test_compressed_block_is_refused(tmp_path):
    prefix = write_bundle(tmp_path / "m.ckpt", {"w": np.ones(2, np.float32)})
    raw = bytearray(index_file(prefix).read_bytes())
    # the first data block starts at 0; its type byte follows it (size from the index block)
    bundle = TensorBundle(prefix)
    size = bundle.index_info["data_block_sizes"][0]
    raw[size] = 1
    index_file(prefix).write_bytes(bytes(raw))
    with pytest.raises(CheckpointFormatError, match="compressed") as e:
        TensorBundle(prefix)
    assert str(index_file(prefix)) in str(e.value)
