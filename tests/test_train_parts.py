"""Engine parts that need no trained network: schedules, checkpoint files, gradient accumulation."""

import builtins
import copy
import io
import hashlib
from pathlib import Path

import pytest
import torch

from prbench.cards import Card
from prbench.errors import CardError
from prbench.train import (CheckpointError, Recipe, bn_decay, latest_checkpoint, learning_rate,
                           read_checkpoint, save_checkpoint, split_descriptors, train_step)
from prbench.losses import build_loss

TRAIN = {"queries_per_batch": 2, "positives": 2, "negatives": 18, "other_negative": 1, "epochs": 20,
         "optimizer": "tf_adam", "lr": 5e-5, "lr_decay": {"every": 5, "factor": 0.9, "floor": 1e-5},
         "bn_decay": {"init": 0.5, "rate": 0.5, "step": 200000, "clip": 0.99}, "rotation": False,
         "mining": {"name": "latent_knn", "start_epoch": 6, "refresh_every": 700, "refresh_offset": 29,
                    "sampled": 4000, "hard": 10}}


def card(**train):
    data = {"name": "t", "model": {"num_points": 4096}, "loss": {"name": "lazy_quadruplet"},
            "train": {**copy.deepcopy(TRAIN), **train}, "eval": {"batch_size": 8}}
    return Card("method", "t", Path("methods/t.yaml"), data, "paper", [])


def test_learning_rate_schedule_is_the_tf_one():
    r = Recipe.from_card(card())
    # 5e-5 · 0.9^(epoch // 5): 5e-5, 4.5e-5, 4.05e-5, 3.645e-5
    assert [learning_rate(r, e) for e in (0, 4)] == [5e-5, 5e-5]
    assert learning_rate(r, 5) == pytest.approx(4.5e-5, rel=1e-12)
    assert learning_rate(r, 14) == pytest.approx(4.05e-5, rel=1e-12)
    assert learning_rate(r, 19) == pytest.approx(3.645e-5, rel=1e-12)
    # the PyTorch port: 5e-6 floored at 1e-5 gives a constant 1e-5
    port = Recipe.from_card(card(lr=5e-6))
    assert learning_rate(port, 0) == learning_rate(port, 19) == 1e-5


def test_bn_decay_schedule_is_the_tf_one():
    r = Recipe.from_card(card())  # B_q = 2, step size 200000
    # min(0.99, 1 - 0.5 · 0.5^floor(step · 2 / 200000))
    assert bn_decay(r, 0) == 0.5
    assert bn_decay(r, 99_999) == 0.5          # floor(199998 / 200000) = 0
    assert bn_decay(r, 100_000) == 0.75        # 1 - 0.5 · 0.5
    assert bn_decay(r, 300_000) == 0.9375      # 1 - 0.5 · 0.5^3
    assert bn_decay(r, 1_000_000) == 0.99      # 1 - 0.5^11 > 0.99: clipped


def test_recipe_errors_name_the_card_and_the_key():
    bad = card()
    del bad.data["train"]["lr"]
    with pytest.raises(CardError, match=r"methods/t\.yaml\) has no train\.lr"):
        Recipe.from_card(bad)
    with pytest.raises(CardError, match="train.positives must be int, got 'two'"):
        Recipe.from_card(card(positives="two"))
    with pytest.raises(CardError, match="train.optimizer must be one of tf_adam, torch_adam, adam, momentum"):
        Recipe.from_card(card(optimizer="lbfgs"))
    with pytest.raises(CardError, match="other_negative must be 1"):
        Recipe.from_card(card(other_negative=0))


# -- checkpoint files ------------------------------------------------------------------------------

def payload(step):
    return {"step": step, "weights": torch.arange(1000, dtype=torch.float32) * step}


def test_checkpoint_round_trip_and_damage_is_detected(tmp_path):
    p = save_checkpoint(tmp_path / "step-000000001.ckpt", payload(1))
    state = read_checkpoint(p)
    assert state["step"] == 1 and torch.equal(state["weights"], payload(1)["weights"])
    data = p.read_bytes()
    (tmp_path / "trunc.ckpt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="is truncated"):
        read_checkpoint(tmp_path / "trunc.ckpt")
    flipped = bytearray(data)
    flipped[-100] ^= 0xFF
    (tmp_path / "flip.ckpt").write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match="is corrupt: its SHA-256"):
        read_checkpoint(tmp_path / "flip.ckpt")
    (tmp_path / "plain.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a prbench checkpoint"):
        read_checkpoint(tmp_path / "plain.ckpt")
    newer = data.replace(b"PRBENCH-CHECKPOINT\n1 ", b"PRBENCH-CHECKPOINT\n2 ", 1)
    (tmp_path / "v2.ckpt").write_bytes(newer)
    with pytest.raises(CheckpointError, match="has checkpoint format 2; .* reads format 1"):
        read_checkpoint(tmp_path / "v2.ckpt")


class _Evil:
    def __reduce__(self):
        return (exec, ("import builtins; builtins.PRBENCH_PWNED = True",))


def test_a_checkpoint_never_executes_code(tmp_path):
    buf = io.BytesIO()
    torch.save({"step": 1, "x": _Evil()}, buf)
    blob = buf.getvalue()
    header = f"PRBENCH-CHECKPOINT\n1 {len(blob)} {hashlib.sha256(blob).hexdigest()}\n".encode()
    (tmp_path / "evil.ckpt").write_bytes(header + blob)  # well-formed, valid hash
    with pytest.raises(CheckpointError, match="cannot be loaded"):
        read_checkpoint(tmp_path / "evil.ckpt")
    assert not getattr(builtins, "PRBENCH_PWNED", False)


def test_latest_checkpoint_skips_a_corrupt_one_for_the_previous(tmp_path, caplog):
    for step in (1, 2, 3):
        save_checkpoint(tmp_path / f"step-{step:09d}.ckpt", payload(step))
    last = tmp_path / "step-000000003.ckpt"
    last.write_bytes(last.read_bytes()[:-10])  # truncated by a crash of the disk, say
    path, state = latest_checkpoint(tmp_path)
    assert path.name == "step-000000002.ckpt" and state["step"] == 2
    assert "step-000000003.ckpt is truncated" in caplog.text
    assert (tmp_path / "step-000000003.corrupt").exists() and not last.exists()
    assert latest_checkpoint(tmp_path / "empty") is None


# -- one step --------------------------------------------------------------------------------------

class PlainNet(torch.nn.Module):
    """No BatchNorm: chunked accumulation must give the full batch's gradient."""

    def __init__(self):
        super().__init__()
        self.a = torch.nn.Linear(3, 8)
        self.b = torch.nn.Linear(8, 4)

    def forward(self, x):
        h = torch.relu(self.a(x)).max(dim=1).values
        return torch.nn.functional.normalize(self.b(h), dim=-1)


class BNNet(PlainNet):
    def __init__(self):
        super().__init__()
        self.bn = torch.nn.BatchNorm1d(8)

    def forward(self, x):
        h = torch.relu(self.a(x)).max(dim=1).values
        return torch.nn.functional.normalize(self.b(self.bn(h)), dim=-1)


def grads(model, clouds, accumulate):
    model.zero_grad()
    loss = train_step(model, build_loss("lazy_quadruplet"), clouds, 2, 2, 3, accumulate=accumulate)
    return loss, [p.grad.clone() for p in model.parameters()]


def test_accumulation_gives_the_full_batch_gradient_without_batchnorm():
    torch.manual_seed(0)
    model = PlainNet().double()
    clouds = torch.randn(2 * 7, 16, 3, dtype=torch.float64)  # B_q = 2 tuples of 1 + 2 + 3 + 1
    l1, g1 = grads(model, clouds, 1)
    for k in (2, 3, 14):
        lk, gk = grads(model, clouds, k)
        assert lk.item() == pytest.approx(l1.item(), rel=1e-12)
        for a, b in zip(g1, gk):
            assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)


def test_accumulation_normalises_each_chunk_and_updates_running_stats_once_per_chunk():
    torch.manual_seed(0)
    model = BNNet().double().train()
    clouds = torch.randn(14, 16, 3, dtype=torch.float64)
    reference = copy.deepcopy(model)
    train_step(model, build_loss("lazy_quadruplet"), clouds, 2, 2, 3, accumulate=2)
    with torch.no_grad():  # what the docstring promises: one EMA update per chunk of 7 clouds
        reference(clouds[:7])
        reference(clouds[7:])
    assert torch.allclose(model.bn.running_mean, reference.bn.running_mean, rtol=0, atol=0)
    assert torch.equal(model.bn.running_var, reference.bn.running_var)
    assert int(model.bn.num_batches_tracked) == 2


def test_a_non_finite_loss_is_not_back_propagated():
    model = PlainNet()
    nan_loss = lambda q, p, n, o: (q.sum() * float("nan"))  # noqa: E731
    for k in (1, 2):
        model.zero_grad()
        loss = train_step(model, nan_loss, torch.randn(14, 8, 3), 2, 2, 3, accumulate=k)
        assert torch.isnan(loss)
        assert all(p.grad is None for p in model.parameters())


def test_split_descriptors_follows_the_tuple_layout():
    d = torch.arange(14, dtype=torch.float32).view(14, 1)  # tuple 0: rows 0..6, tuple 1: rows 7..13
    q, pos, neg, other = split_descriptors(d, 2, 2, 3)
    assert q[:, 0].tolist() == [0, 7]
    assert pos[..., 0].tolist() == [[1, 2], [8, 9]]
    assert neg[..., 0].tolist() == [[3, 4, 5], [10, 11, 12]]
    assert other[:, 0].tolist() == [6, 13]
