"""Contract tests of every registered method (the smoke profile, tiny clouds), the paper-profile
parameter counts, build_model's API and the method cards' recipes."""

import copy

import pytest
import torch

import prbench
from prbench.catalog import load_card, profile_names
from prbench.errors import CardError, PrbenchError, UnknownNameError
from prbench.models import PlaceRecognitionNet, build_model, count_parameters
from prbench.nn.layers import BatchNorm, DenseBN
from prbench.catalog import METHODS

pytestmark = pytest.mark.usefixtures("one_thread")

METHOD_NAMES = METHODS.names()
# the smoke profile (methods/_profiles.yaml) shrinks the common model keys; pin them here too so
# the tests stay small whatever the profile says
SMALL = dict(local_dim=32, clusters=4, output_dim=16)


def small(name, **kw):
    profile = "smoke" if "smoke" in profile_names("methods") else "paper"
    return build_model(name, profile, **{**SMALL, **kw})


def clouds(b, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, n, 3, generator=g) * 2 - 1) * torch.tensor([1.0, 1.0, 0.4])


def test_every_method_of_the_paper_is_registered():
    assert set(METHOD_NAMES) >= {"pn_vlad", "pcan", "pnpp_vlad", "pn_vlad_s", "pn_vlad_oe", "pn_vlad_soe", "soe"}


@pytest.mark.parametrize("method", METHOD_NAMES)
@pytest.mark.parametrize("n", [64, 97, 256])
def test_output_is_b_by_d_unit_norm_finite_for_any_n(method, n):
    torch.manual_seed(0)
    model = small(method)
    out = model(clouds(3, n))
    assert isinstance(model, torch.nn.Module) and hasattr(model, "card")
    assert out.shape == (3, model.embed_dim) == (3, 16)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out.norm(dim=1), torch.ones(3), rtol=0, atol=1e-5)


def _pre_bn_biases(model):
    """Biases directly in front of a batch norm: their gradient is exactly 0 in training mode (BN
    removes the mean); TF has them as trainable variables all the same."""
    return {f"{name}.dense.bias" for name, m in model.named_modules() if isinstance(m, DenseBN) and m.bn is not None}


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_every_parameter_gets_a_gradient(method):
    torch.manual_seed(1)
    model = small(method).train()
    direction = torch.randn(model.embed_dim)
    (model(clouds(4, 128)) @ direction).sum().backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
    # at initialisation the T-Nets' last layers (weights 0, TF's init) and the self-attention's γ
    # (0) hide the layers behind them; move those off zero, as the first step does
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("transform.weight") or name.endswith("attention.gamma"):
                p.normal_(0.0, 0.1)
    model.zero_grad()
    (model(clouds(4, 128, seed=1)) @ direction).sum().backward()
    exempt = _pre_bn_biases(model)
    dead = [n for n, p in model.named_parameters() if n not in exempt and not p.grad.abs().sum() > 0]
    assert dead == []


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_eval_mode_is_deterministic_and_each_cloud_independent(method):
    torch.manual_seed(2)
    model = small(method)
    x = clouds(3, 128, seed=2)
    model(x)                                             # one training pass moves the BN statistics
    bns = [m for m in model.modules() if isinstance(getattr(m, "running_mean", None), torch.Tensor)]
    stats = [b.running_mean.clone() for b in bns]
    model.eval()
    with torch.no_grad():
        a, b = model(x), model(x)
        one = model(x[1:2])
    assert torch.equal(a, b)
    torch.testing.assert_close(one, a[1:2], rtol=1e-5, atol=1e-6)   # padding clouds change nothing
    assert all(torch.equal(s, m.running_mean) for s, m in zip(stats, bns))


# -- parameter counts (paper profile) --------------------------------------------------------------

PAPER_COUNTS = {
    # computed from the published layer definitions (reference §4), TF trainable variables
    "pn_vlad": 19_784_393,        # 19.78 M (PointNetVLAD: T-Nets 0.80 M + 1.86 M, convs 0.15 M, loupe 16.97 M)
    "soe": 19_398_209,            # 19.40 M (PointOE 0.85 M, self-attention 1.57 M, loupe 16.97 M)
    "pn_vlad_soe": 19_398_209,    # SOE-Net's network
    "pcan": 20_423_774,           # PointNetVLAD + the attention map's 639,381
    "pnpp_vlad": 18_056_608,      # prbench's PointNet++ design (no public code)
    "pn_vlad_s": 21_358_794,      # PointNetVLAD + 1,574,401 of self-attention
    "pn_vlad_oe": 17_823_808,     # PointOE + loupe
}


@pytest.mark.parametrize("method", sorted(PAPER_COUNTS))
def test_paper_profile_parameter_counts(method):
    assert count_parameters(method, profile="paper") == PAPER_COUNTS[method]


def test_reference_counts_round_to_the_published_figures():
    assert f"{count_parameters('pointnetvlad') / 1e6:.2f}" == "19.78"
    assert f"{count_parameters('SOE-Net') / 1e6:.2f}" == "19.40"


def test_meta_count_equals_a_real_model():
    model = small("pcan")
    real = sum(p.numel() for p in model.parameters() if p.requires_grad)
    assert count_parameters("pcan", "smoke" if "smoke" in profile_names("methods") else "paper", **SMALL) == real


# -- build_model ---------------------------------------------------------------------------------

def test_aliases_resolve_to_the_canonical_cards():
    for alias, name in [("SOE-Net", "soe"), ("soenet", "soe"), ("PointNetVLAD", "pn_vlad"),
                        ("pn++vlad", "pnpp_vlad"), ("PN_VLAD-S", "pn_vlad_s"), ("pn_vlad-oe", "pn_vlad_oe"),
                        ("pn_vlad-soe", "pn_vlad_soe")]:
        assert METHODS.canonical(alias) == name


def test_overrides_of_the_model_section():
    m = small("soe", output_dim=8)
    assert m.embed_dim == 8 and m.card["model"]["output_dim"] == 8
    m = small("soe", **{"model.output_dim": 12})
    assert m.embed_dim == 12
    m = small("soe", **{"backbone.radii": [0.2, 0.2, 0.3, 0.6]})
    assert [u.radius for u in m.backbone.units] == [0.2, 0.2, 0.3, 0.6]
    assert small("soe", output_dim=None).embed_dim == 16          # None never clobbers
    with pytest.raises(UnknownNameError, match="model.output_dim"):
        small("soe", output_dims=128)
    with pytest.raises(CardError, match="integer"):
        small("soe", output_dim="big")


def test_cards_and_dicts_are_taken_as_resolved():
    card = load_card("methods", "pn_vlad", profile="paper", overrides=["model.local_dim=32",
                                                                       "model.clusters=4", "model.output_dim=8"])
    m = build_model(card)
    assert m.embed_dim == 8 and m.card["name"] == "pn_vlad" and m.card["loss"]["positive"] == "closest"
    data = copy.deepcopy(card.data)
    data["model"]["backbone"]["nope"] = 1
    with pytest.raises(UnknownNameError, match="model.backbone.nope"):
        build_model(data)
    data["model"]["backbone"] = {"name": "pointnett"}
    with pytest.raises(UnknownNameError, match="pointnet"):
        build_model(data)
    data["model"]["backbone"] = {"name": "pointnet", "out_dim": 3}
    with pytest.raises(CardError, match="local_dim"):
        build_model(data)


def test_bad_input_shape_is_a_user_error():
    with pytest.raises(PrbenchError, match=r"\(B, N, 3\)"):
        small("pn_vlad")(torch.zeros(2, 64, 4))


def test_set_bn_decay_drives_the_tf_util_batch_norms_only():
    m = small("pcan")
    m.set_bn_decay(0.75)
    scheduled = m.batch_norms(scheduled=True)
    assert scheduled and all(b.momentum == pytest.approx(0.25) for b in scheduled)
    # T-Nets are scheduled; the loupe keeps 0.999; PCAN's attention map tf_util's default 0.9
    assert all(b.scheduled for b in m.backbone.input_tnet.modules() if isinstance(b, BatchNorm))
    fixed = {round(b.momentum, 6) for b in m.batch_norms(scheduled=False)}
    assert fixed == {0.001, 0.1}
    soe = small("soe")
    soe.set_bn_decay(0.99)
    assert all(b.momentum == pytest.approx(0.01) for u in soe.backbone.units for b in u.modules()
               if isinstance(b, BatchNorm))
    with pytest.raises(PrbenchError):
        soe.set_bn_decay(1.5)


def test_model_card_is_the_resolved_card():
    m = small("soe")
    assert m.card["name"] == "soe" and m.card["loss"]["name"] == "hphn_quadruplet"
    assert m.card["model"]["local_dim"] == 32


def test_package_level_build_model():
    assert prbench.build_model is build_model


# -- method cards --------------------------------------------------------------------------------

COMMON = ["model.num_points", "model.local_dim", "model.clusters", "model.output_dim", "model.gating",
          "model.backbone", "model.attention", "model.aggregator",
          "loss.name", "loss.margin", "loss.second_margin", "loss.positive",
          "train.queries_per_batch", "train.positives", "train.negatives", "train.other_negative",
          "train.epochs", "train.optimizer", "train.lr", "train.lr_decay.every", "train.lr_decay.factor",
          "train.lr_decay.floor", "train.bn_decay.init", "train.bn_decay.rate", "train.bn_decay.step",
          "train.bn_decay.clip", "train.rotation", "train.mining.name", "train.mining.start_epoch",
          "train.mining.refresh_every", "train.mining.refresh_offset", "train.mining.sampled",
          "train.mining.hard", "eval.batch_size"]
MISSING = object()


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_cards_have_the_common_keys_at_their_paths(method):
    card = load_card("methods", method, profile="paper")
    for key in COMMON:
        assert card.get(key, MISSING) is not MISSING, key
    assert card.get("model.num_points") == 4096 and card.get("model.local_dim") == 1024
    assert card.get("model.clusters") == 64 and card.get("model.output_dim") == 256
    assert card.get("train.epochs") == 20 and card.get("train.lr") == 5e-5
    bn = {k: card.get(f"train.bn_decay.{k}") for k in ("init", "rate", "step", "clip")}
    assert bn == {"init": 0.5, "rate": 0.5, "step": 200000, "clip": 0.99}
    lr = {k: card.get(f"train.lr_decay.{k}") for k in ("every", "factor", "floor")}
    assert lr == {"every": 5, "factor": 0.9, "floor": 1e-5}
    assert card.get("train.mining.start_epoch") == 6 and card.get("train.mining.refresh_offset") == 29
    assert card.get("train.mining.sampled") == 4000


def test_recipes_follow_the_published_code():
    pn = load_card("methods", "pn_vlad").data
    assert (pn["train"]["queries_per_batch"], pn["train"]["positives"], pn["train"]["negatives"]) == (2, 2, 18)
    assert pn["train"]["rotation"] is False and pn["eval"]["batch_size"] == 51
    assert (pn["train"]["mining"]["refresh_every"], pn["train"]["mining"]["hard"]) == (700, 10)
    assert pn["loss"] == {"name": "lazy_quadruplet", "margin": 0.5, "second_margin": 0.2, "positive": "closest"}
    pcan = load_card("methods", "pcan").data
    assert (pcan["train"]["queries_per_batch"], pcan["train"]["negatives"], pcan["train"]["rotation"]) == (1, 8, True)
    assert (pcan["train"]["mining"]["refresh_every"], pcan["train"]["mining"]["hard"]) == (10000, 5)
    assert pcan["loss"]["name"] == "lazy_quadruplet" and pcan["loss"]["positive"] == "closest"
    assert pcan["eval"]["batch_size"] == 11
    soe = load_card("methods", "soe").data
    assert soe["loss"]["name"] == "hphn_quadruplet" and soe["loss"]["margin"] == 0.5
    assert soe["loss"]["positive"] == "hardest"
    assert (soe["train"]["queries_per_batch"], soe["train"]["negatives"], soe["train"]["rotation"]) == (1, 8, True)
    for name in ("pn_vlad_s", "pn_vlad_oe", "pn_vlad_soe", "pnpp_vlad"):   # Table 3: lazy quadruplet
        card = load_card("methods", name).data
        assert card["loss"]["name"] == "lazy_quadruplet" and card["loss"]["positive"] == "hardest"
    assert load_card("methods", "pn_vlad_soe").data["model"] == soe["model"]


def test_loss_and_miner_names_are_registered():
    from prbench.catalog import LOSSES, MINERS

    for method in METHOD_NAMES:
        card = load_card("methods", method).data
        assert card["loss"]["name"] in LOSSES
        assert card["train"]["mining"]["name"] in MINERS


def test_table_overrides_reach_the_model():
    card = load_card("methods", "soe", overrides=["model.output_dim=512", "loss.margin=0.7"])
    assert card.get("model.output_dim") == 512 and card.get("loss.margin") == 0.7
    assert count_parameters(card) > count_parameters("soe")


def test_list_methods_shows_parameter_counts_and_losses(capsys):
    from prbench.cli import main

    assert main(["list", "methods"]) == 0
    out = capsys.readouterr().out
    for name in METHOD_NAMES:
        assert name in out
    assert "19.78 M" in out and "19.40 M" in out and "20.42 M" in out
    assert "hphn_quadruplet" in out and "lazy_quadruplet" in out
