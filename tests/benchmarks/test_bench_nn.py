"""Model benchmarks (skipped by default; ``pytest tests/benchmarks/test_bench_nn.py --benchmark-only``).

Each fast path runs beside the straightforward implementation it replaces, so the report reads as
a ratio on the same machine (the CPU is shared: read the best of the rounds, ``min``):

* S8N at N = 4096: the exact chunked search (one search at the largest radius serving the four
  PointOE radii) vs the dense ``N × N`` reference, once per unit as a plain port would run it;
* self-attention at N = 4096 (C = 1024, C/4 = 256): the chunked forward + backward vs the plain
  ``softmax(g fᵀ) h`` with its ``N × N`` matrices;
* one training step (forward + backward + Adam; a simple stand-in loss on the descriptors) of every
  method at the paper profile batch (12 clouds × 4096 points; PointNetVLAD also at its own 44) and
  at the cpu profile's batch (``methods/_profiles.yaml``; a cpu-like fallback when it has none);
* PointNetVLAD's 44 × 4096 step with the plain PyTorch layers (``nn.BatchNorm`` composition, the
  T-Net's full 1024-wide backward, ``F.normalize``) in place of the fused ones;
* training-mode batch norm of a row matrix (12 clouds × 1024 points × 64 channels, SOE-Net's
  first OE unit at the cpu profile), forward: prbench's two-pass statistics (issue 11,
  item 6: 2.5e-6 error where the one-pass kernel has 6e-5) vs ``torch.native_batch_norm``.

Peak memory: ``extra_info["peak_rss_gb"]`` is the process's peak resident set during the rounds
(``VmHWM``, reset through ``/proc/self/clear_refs`` before them; Linux only) and
``extra_info["peak_above_start_gb"]`` the part above the resident set when they began.
"""

from __future__ import annotations

import contextlib

import pytest
import torch

N = 4096


def _status(field: str) -> float | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field):
                    return int(line.split()[1]) / 2 ** 20        # kB -> GB
    except OSError:
        return None
    return None


@contextlib.contextmanager
def peak_memory(benchmark):
    """Record the peak RSS of the enclosed rounds in ``benchmark.extra_info``."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        ok = True
    except OSError:
        ok = False
    start = _status("VmRSS:")
    yield
    if ok and start is not None:
        peak = _status("VmHWM:")
        benchmark.extra_info["peak_rss_gb"] = round(peak, 3)
        benchmark.extra_info["peak_above_start_gb"] = round(peak - start, 3)


def _cloud(b: int, n: int = N, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, n, 3, generator=g) * 2 - 1) * torch.tensor([1.0, 1.0, 0.3])


# -- batch norm statistics -------------------------------------------------------------------------

@pytest.mark.parametrize("impl", ["two_pass", "native_one_pass"])
def test_bench_batch_norm_rows_training(benchmark, impl):
    """The training-mode forward (statistics, normalisation, running averages); the backward is
    the same formula either way."""
    from prbench.nn.layers import BatchNorm

    g = torch.Generator().manual_seed(0)
    x = torch.randn(12 * 1024, 64, generator=g) + 18.0
    bn = BatchNorm(64).train()
    if impl == "two_pass":
        def step():
            with torch.no_grad():
                return bn(x)
    else:
        def step():
            with torch.no_grad():
                return torch.native_batch_norm(x, bn.weight, bn.bias, bn.running_mean, bn.running_var, True,
                                               bn.momentum, bn.eps)[0]
    benchmark.pedantic(step, rounds=50, warmup_rounds=5)


# -- S8N -------------------------------------------------------------------------------------------

RADII = (0.1, 0.1, 0.25, 0.5)      # SOE-Net's four OE units


def test_bench_s8n_chunked(benchmark):
    from prbench.nn.orientation import octant_nearest, s8n_select

    xyz = _cloud(1)

    def search():
        nearest = octant_nearest(xyz, max(RADII))
        return [s8n_select(nearest, r) for r in RADII]

    with peak_memory(benchmark):
        benchmark.pedantic(search, rounds=5, warmup_rounds=1)


def test_bench_s8n_dense_reference(benchmark):
    """The straightforward search: the whole N × N matrices, once per OE unit."""
    from prbench.nn.orientation import s8n_reference

    xyz = _cloud(1)
    with peak_memory(benchmark):
        benchmark.pedantic(lambda: [s8n_reference(xyz, r) for r in RADII], rounds=3, warmup_rounds=1)


# -- self-attention --------------------------------------------------------------------------------

def _qkv(b=1):
    g = torch.Generator().manual_seed(0)
    q = (torch.randn(b, N, 256, generator=g) * 0.05).requires_grad_()
    k = (torch.randn(b, N, 256, generator=g) * 0.05).requires_grad_()
    v = torch.randn(b, N, 1024, generator=g).requires_grad_()
    return q, k, v


@pytest.mark.parametrize("impl", ["chunked", "plain"])
def test_bench_self_attention_forward_backward(benchmark, impl):
    from prbench.nn.attention import attention, attention_reference

    q, k, v = _qkv()
    fn = attention if impl == "chunked" else attention_reference

    def step():
        q.grad = k.grad = v.grad = None
        fn(q, k, v).sum().backward()

    with peak_memory(benchmark):
        benchmark.pedantic(step, rounds=3, warmup_rounds=1)


# -- training steps --------------------------------------------------------------------------------

def _methods():
    try:
        from prbench.catalog import METHODS

        return METHODS.names()
    except Exception:  # noqa: BLE001 - no cards: nothing to parametrise
        return []


def _cpu_config():
    """The cpu profile's model sizes and batch composition, or a cpu-like fallback."""
    from prbench.catalog import profile_names

    if "cpu" in profile_names("methods"):
        return "cpu", {}
    return "paper", {"num_points": 1024, "local_dim": 256, "clusters": 16}


def _step_fn(model, clouds):
    opt = torch.optim.Adam(model.parameters(), lr=5e-5)
    direction = torch.randn(model.embed_dim, generator=torch.Generator().manual_seed(1))

    def step():
        opt.zero_grad(set_to_none=True)
        d = model(clouds)
        # a stand-in loss on the descriptors: every descriptor contributes
        ((d @ direction) ** 2).sum().backward()
        opt.step()

    return step


def _run_step(benchmark, method, clouds_per_step, profile="paper", rounds=3, **overrides):
    from prbench.catalog import load_card
    from prbench.models import build_model

    card = load_card("methods", method, profile=profile)
    n = int(overrides.get("num_points", card.get("model.num_points")))
    torch.manual_seed(0)
    model = build_model(card, **{k: v for k, v in overrides.items() if k != "num_points"}).train()
    clouds = _cloud(clouds_per_step, n)
    benchmark.extra_info.update(method=method, profile=profile, clouds=clouds_per_step, points=n,
                                threads=torch.get_num_threads())
    with peak_memory(benchmark):
        benchmark.pedantic(_step_fn(model, clouds), rounds=rounds, warmup_rounds=1)


@pytest.mark.parametrize("method", _methods())
def test_bench_train_step_paper(benchmark, method):
    """Paper profile, the PCAN/SOE-Net batch: 1 query · (1 + 2 + 8 + 1) = 12 clouds of 4096 points."""
    _run_step(benchmark, method, 12)


def test_bench_train_step_pointnetvlad_44(benchmark):
    """PointNetVLAD at its own batch: 2 queries · (1 + 2 + 18 + 1) = 44 clouds of 4096 points
    (target: ≤ 13 s and ≤ 4 GB on the 2-core test machine)."""
    _run_step(benchmark, "pn_vlad", 44)


@pytest.mark.parametrize("method", _methods())
def test_bench_train_step_cpu(benchmark, method):
    """The cpu profile's model at its batch composition (or 12 clouds × 1024 points, local_dim
    256, K = 16 when the profile is not defined)."""
    from prbench.catalog import load_card

    profile, overrides = _cpu_config()
    card = load_card("methods", method, profile=profile)
    clouds = int(card.get("train.queries_per_batch")) * (2 + int(card.get("train.positives"))
                                                         + int(card.get("train.negatives")))
    _run_step(benchmark, method, clouds, profile=profile, rounds=5, **overrides)


def test_bench_train_step_pointnetvlad_44_plain_layers(benchmark, monkeypatch):
    """The same step with plain PyTorch layers in place of the fused ones: ``F.batch_norm`` (and
    ``nn.BatchNorm``'s backward), the T-Nets' last conv + BN + ReLU + max-pool through autograd,
    ``F.normalize(relu(x))``."""
    import torch.nn.functional as F

    from prbench.nn import layers, orientation, pointnet, pointnet2

    def bn_rows(x, bn, relu=False):
        y = F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, bn.training,
                         float(bn.momentum), bn.eps)
        return y.relu() if relu else y

    def dense_bn_relu_max(h, layer, batch):
        y = layer.bn(layer.dense(h), relu=True)
        return y.view(batch, -1, y.shape[-1]).amax(1)

    def relu_l2(x):
        return F.normalize(x.relu(), dim=1, eps=1e-6)

    monkeypatch.setattr(layers, "bn_rows", bn_rows)
    monkeypatch.setattr(pointnet, "dense_bn_relu_max", dense_bn_relu_max)
    for mod in (pointnet, pointnet2, orientation):
        monkeypatch.setattr(mod, "relu_l2_normalize", relu_l2)
    _run_step(benchmark, "pn_vlad", 44, rounds=2)



# -- descriptor extraction -------------------------------------------------------------------------

@pytest.mark.parametrize("profile", ["paper", "cpu"])
@pytest.mark.parametrize("method", _methods())
def test_bench_extract_descriptors(benchmark, method, profile):
    """Descriptor extraction as ``prbench run`` embeds an evaluation set: eval mode, no gradients,
    the card's ``eval.batch_size`` clouds per forward pass; ``extra_info["clouds_per_second"]``."""
    from prbench.catalog import load_card
    from prbench.embed import embed_clouds
    from prbench.models import build_model

    card = load_card("methods", method, profile=profile)
    batch = int(card.get("eval.batch_size"))
    n, total = int(card.get("model.num_points")), (2 * batch if profile == "paper" else 8 * batch)
    torch.manual_seed(0)
    model = build_model(card)
    clouds = _cloud(total, n).numpy()

    def run():
        embed_clouds(model, clouds, batch_size=batch, progress=False)

    benchmark.extra_info.update(method=method, profile=profile, clouds=total, points=n, batch=batch,
                                threads=torch.get_num_threads())
    benchmark.pedantic(run, rounds=2, warmup_rounds=1)
    benchmark.extra_info["clouds_per_second"] = round(total / benchmark.stats.stats.min, 1)
