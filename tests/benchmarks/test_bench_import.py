"""``prbench import`` of a paper-size checkpoint, and embedding with imported paper-size weights
(skipped by default; ``pytest tests/benchmarks/test_bench_import.py --benchmark-only``).

The checkpoint is PointNetVLAD's at the authors' full size (19,784,393 trainable parameters, an
80 MB ``.data`` shard plus the index), written under the authors' names and layouts from a seeded
prbench network (the names come from ``shared/data/original-graphs/pn_vlad``, so the benchmark
skips without that folder):

* ``test_bench_import_paper_checkpoint``: the whole import (index parsed, every tensor read and its
  CRC32C checked, mapped, checked against the network, written as safetensors with the SHA-256 of
  every source file);
* ``test_bench_torch_load_same_tensors``: beside it, ``torch.load(weights_only=True)`` of the same
  state dict from one torch file: the floor for reading 80 MB of weights, so the import reads as a
  ratio to it;
* ``test_bench_load_imported_weights``: ``build_model(weights=FILE)`` of the import's output;
* ``test_bench_embed_paper``: clouds per second of each released method's network at the paper
  profile (4,096 points, eval mode, its card's evaluation batch), the rate behind the README's
  "how long an evaluation takes on a CPU".
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import torch

import prbench
from prbench.tfbundle import TensorBundle, write_bundle
from prbench.tfimport import import_checkpoint, to_tensorflow
from shared_data import shared_data

GRAPHS = shared_data("original-graphs", "pn_vlad/model.ckpt.index", "pcan/model.ckpt.index", "soe/model.ckpt.index")
pytestmark = pytest.mark.skipif(GRAPHS is None, reason="needs shared/data/original-graphs (the authors' names)")


def _paper_checkpoint(method: str, folder: Path) -> Path:
    torch.manual_seed(0)
    net = prbench.build_model(method, "paper")
    like = {n: e.shape for n, e in TensorBundle(GRAPHS / method).entries.items()}
    tensors = to_tensorflow(net.state_dict(), like)
    tensors["Variable"] = np.int32(0)
    prefix = folder / method / "model.ckpt"
    prefix.parent.mkdir(parents=True, exist_ok=True)
    write_bundle(prefix, tensors)
    return prefix


@pytest.fixture(scope="module")
def paper_ckpt(tmp_path_factory):
    return _paper_checkpoint("pn_vlad", tmp_path_factory.mktemp("paper"))


def test_bench_import_paper_checkpoint(benchmark, paper_ckpt, tmp_path):
    size = sum(p.stat().st_size for p in paper_ckpt.parent.glob("model.ckpt.*"))
    benchmark.extra_info["checkpoint_mb"] = round(size / 1e6, 1)
    out = tmp_path / "w.safetensors"
    report = benchmark.pedantic(import_checkpoint, args=(paper_ckpt, "pn_vlad", out), rounds=5, iterations=1,
                                warmup_rounds=1)
    assert report.parameters == 19_784_393


def test_bench_torch_load_same_tensors(benchmark, paper_ckpt, tmp_path):
    state = {k: torch.from_numpy(v.copy()) for k, v in TensorBundle(paper_ckpt).read_all().items()}
    path = tmp_path / "state.pt"
    torch.save(state, path)

    def load():
        return torch.load(io.BytesIO(path.read_bytes()), weights_only=True)

    benchmark.pedantic(load, rounds=5, iterations=1, warmup_rounds=1)


def test_bench_load_imported_weights(benchmark, paper_ckpt, tmp_path):
    out = tmp_path / "w.safetensors"
    import_checkpoint(paper_ckpt, "pn_vlad", out)
    benchmark.pedantic(prbench.build_model, args=("pn_vlad",), kwargs={"weights": out}, rounds=5, iterations=1)


@pytest.mark.parametrize("method", ["pn_vlad", "pcan", "soe"])
def test_bench_embed_paper(benchmark, method, tmp_path):
    out = tmp_path / "w.safetensors"
    import_checkpoint(_paper_checkpoint(method, tmp_path), method, out)
    net = prbench.build_model(method, "paper", weights=out)
    batch = int(net.card.get("eval", {}).get("batch_size", 16))
    clouds = torch.rand(batch, 4096, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1

    def embed():
        with torch.no_grad():
            return net(clouds)

    benchmark.extra_info.update(batch=batch, threads=torch.get_num_threads())
    benchmark.pedantic(embed, rounds=2, iterations=1, warmup_rounds=1)
    benchmark.extra_info["clouds_per_second"] = round(batch / benchmark.stats.stats.min, 2)
