"""prbench's training engine against the authors' own train ops, step for step.

Ground truth: ``shared/data/original-graphs/training-steps/`` (its README): PointNetVLAD's
``train_pointnetvlad.py`` and SOE-Net's ``train.py`` run in TensorFlow for 20 Adam steps on 20
seeded tuples, with their per-step losses, learning rates and batch-norm decays and their whole
state (weights, moving statistics, Adam moments) after step 1 (and after step 20 for SOE-Net).
Here the engine (``prbench.train.engine._Engine``: the card, the model, the optimiser and the
schedules as a run builds them; one :meth:`~prbench.train.engine._Engine.train_batch` per step)
starts from the same weights and takes the same steps. The bounds are the README's measurements
with headroom; the negative controls show that ``torch.optim.Adam`` and the Bessel-corrected
T-Net variance each fail them.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from prbench.catalog import load_card
from prbench.tfimport import map_checkpoint, model_scope, target_of
from prbench.train.engine import _Engine
from prbench.train.recipe import bn_decay, learning_rate

from shared_data import missing_reason, shared_data

FIXTURE = shared_data("original-graphs/training-steps", "pn_vlad/steps.npz", "pn_vlad/variables_1.npz",
                      "soe/steps.npz", "soe/variables_1.npz", "soe/variables_20.npz")
pytestmark = pytest.mark.skipif(FIXTURE is None, reason=missing_reason(
    "original-graphs/training-steps", "the authors' 20-step training fixtures"))

#: the fixture's recipe (README, "How prbench was driven"): the cpu profile's widths are the
#: fixture's, with the paper card's training values and the fixture's one-query tuple
FIXTURE_SETS = ["model.num_points=256", "train.lr=5e-05", "train.bn_decay.step=200000",
                "train.bn_decay.unscheduled=null", "train.queries_per_batch=1", "train.positives=2",
                "train.negatives=8", "train.accumulate=1"]
#: variables whose gradient is analytically zero (TF's is rounding noise that Adam turns into
#: steps of order lr): left out of the weight and moment comparisons, as in the README
ZERO_GRADIENT = {
    "pn_vlad": re.compile(r"transform_net[12]/(tconv[123]|tfc[12])/biases|transform_net[12]/tconv3/bn/beta"),
    "soe": re.compile(r"layer0_c[0-3]/conv[012]/biases"),
}


def _load(method: str, name: str) -> dict[str, np.ndarray]:
    with np.load(FIXTURE / method / name) as z:
        return {k: z[k] for k in z.files}


def _engine(method: str, tmp_path, *sets: str) -> _Engine:
    card = load_card("methods", method, profile="cpu", overrides=FIXTURE_SETS + list(sets))
    eng = _Engine(card, [0], tmp_path, tmp_path, validation_set=None, device="cpu", seed=0, resume=False,
                  progress=False, checkpoint_minutes=10.0, max_steps=None, loss=None)
    eng.setup()
    state, _ = map_checkpoint(_load(method, "variables_0.npz"), method)
    missing, unexpected = eng.raw_model.load_state_dict(state, strict=False)
    assert not unexpected and all(k.endswith("num_batches_tracked") for k in missing), (missing, unexpected)
    return eng


class _TF:
    """A TF state (one ``variables_*.npz``) in prbench's layout, by state-dict key."""

    def __init__(self, method: str, arrays: dict[str, np.ndarray]):
        self.arrays = arrays
        names = [n for n in arrays if not n.endswith(("/Adam", "/Adam_1"))]
        scope = model_scope([n for n in names if "/" in n])
        self.zero, slots = set(), {}
        state, _ = map_checkpoint({n: arrays[n] for n in names}, method)
        self.model = {k: v.numpy() for k, v in state.items()}
        for name in names:
            if not name.startswith(scope):
                continue
            t = target_of(name[len(scope):])
            if t is None:
                continue
            if ZERO_GRADIENT[method].fullmatch(name[len(scope):]):
                self.zero.add(t.key)
            for slot, suffix in (("m", "/Adam"), ("v", "/Adam_1")):
                if name + suffix in arrays:
                    a = arrays[name + suffix]
                    # a moment has its variable's layout (a kernel is transposed), never its identity
                    slots.setdefault(slot, {})[t.key] = a if t.kind == "transform-bias" else t.convert(a)
        self.m, self.v = slots.get("m", {}), slots.get("v", {})


def _params(eng: _Engine) -> dict[str, torch.nn.Parameter]:
    return dict(eng.raw_model.named_parameters())


def _update_drift(eng: _Engine, tf: _TF, start: _TF) -> float:
    """‖w − w_TF‖ / ‖w_TF − w_0‖ over the trainable variables (the analytically zero ones left out)."""
    num = den = 0.0
    for k, p in _params(eng).items():
        if k in tf.zero:
            continue
        w = p.detach().double().numpy()
        num += float(((w - tf.model[k]) ** 2).sum())
        den += float(((tf.model[k].astype(np.float64) - start.model[k]) ** 2).sum())
    return (num / den) ** 0.5


def _statistics(eng: _Engine, tf: _TF, which: str) -> float:
    """max over batch norms of max|stat − stat_TF| / max|stat_TF| (``running_mean``/``running_var``)."""
    worst = 0.0
    for k, b in eng.raw_model.state_dict().items():
        if k.endswith(which):
            ref = tf.model[k].astype(np.float64)
            worst = max(worst, float(np.abs(b.double().numpy() - ref).max() / np.abs(ref).max()))
    return worst


def _moments(eng: _Engine, tf: _TF) -> tuple[float, float]:
    """‖m − m_TF‖ / ‖m_TF‖ and the same for v, over the variables with a gradient."""
    out = []
    for slot, ref in (("m", tf.m), ("v", tf.v)):
        num = den = 0.0
        for k, p in _params(eng).items():
            if k in tf.zero:
                continue
            st = eng.optimizer.state[p]
            mine = (st["m"] if slot == "m" else st["v"]) if "m" in st else \
                (st["exp_avg"] if slot == "m" else st["exp_avg_sq"])
            num += float(((mine.double().numpy() - ref[k]) ** 2).sum())
            den += float((ref[k].astype(np.float64) ** 2).sum())
        out.append((num / den) ** 0.5)
    return out[0], out[1]


def _steps(eng: _Engine, method: str, n: int) -> list[float]:
    inputs = np.load(FIXTURE / method / "inputs.npz")["inputs"]
    return [eng.train_batch(torch.from_numpy(inputs[k]), 1) for k in range(n)]


# -- the schedules ---------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["pn_vlad", "soe"])
def test_the_schedules_are_the_train_scripts(method, tmp_path):
    eng = _engine(method, tmp_path)
    steps = _load(method, "steps.npz")
    for k in range(len(steps["step"])):
        assert np.float32(learning_rate(eng.recipe, int(steps["epoch"][k]))) == steps["learning_rate"][k]
        assert np.float32(bn_decay(eng.recipe, int(steps["global_step"][k]))) == steps["bn_decay"][k]
    assert eng.optimizer.param_groups[0]["lr"] == pytest.approx(float(steps["learning_rate"][0]), rel=1e-7)


# -- the optimiser, fed TF's own step-1 gradient ----------------------------------------------------

def _replay_step_1(eng: _Engine, method: str) -> tuple[float, bool, float]:
    """TF's step-1 gradient (``m_1 / (1 − β1)`` in float32) through the engine's optimiser from
    ``variables_0``: the largest weight error (max over variables of max|w − w_TF| / max|w_TF|),
    whether m_1 is bitwise TF's, and v_1's relative error."""
    one_minus_b1 = np.float32(1) - np.float32(0.9)
    tf1 = _TF(method, _load(method, "variables_1.npz"))
    params = _params(eng)
    for k, p in params.items():
        p.grad = torch.from_numpy((tf1.m[k] / one_minus_b1).astype(np.float32)).view_as(p)
    eng.optimizer.step()
    worst, m_exact, v_err = 0.0, True, 0.0
    for k, p in params.items():
        w = p.detach().double().numpy()
        worst = max(worst, float(np.abs(w - tf1.model[k]).max() / np.abs(tf1.model[k]).max()))
        st = eng.optimizer.state[p]
        m = (st["m"] if "m" in st else st["exp_avg"]).numpy()
        v = (st["v"] if "v" in st else st["exp_avg_sq"]).numpy()
        m_exact &= bool(np.array_equal(m, tf1.m[k]))
        v_err = max(v_err, float(np.abs(v - tf1.v[k]).max() / max(np.abs(tf1.v[k]).max(), 1e-30)))
    return worst, m_exact, v_err


@pytest.mark.parametrize("method", ["pn_vlad", "soe"])
def test_the_optimiser_takes_tensorflows_step(method, tmp_path):
    """TF's ApplyAdam arithmetic (ε on the uncorrected sqrt(v), float32 1 − β): fed TF's gradient
    the engine's optimiser reproduces TF's moments bit for bit and its update to rounding."""
    eng = _engine(method, tmp_path)
    worst, m_exact, v_err = _replay_step_1(eng, method)
    assert m_exact, "the first moment is not TF's bit for bit"
    assert v_err < 1e-6, f"v_1 {v_err:.2e} from TF's"
    assert worst < 1e-6, f"w_1 {worst:.2e} from TF's"     # measured 9.6e-8 / 2.8e-8: float32 rounding


@pytest.mark.parametrize("method", ["pn_vlad", "soe"])
def test_torch_adam_does_not_take_tensorflows_step(method, tmp_path):
    """Negative control: torch.optim.Adam (ε on the bias-corrected sqrt(v), float64 1 − β)."""
    eng = _engine(method, tmp_path, "train.optimizer=torch_adam")
    assert isinstance(eng.optimizer, torch.optim.Adam)
    worst, m_exact, _ = _replay_step_1(eng, method)
    assert not m_exact
    # measured 3.5e-4 / 1.5e-4: up to 70 % of a step (lr) on the elements with small gradients
    assert worst > 1e-5, f"torch.optim.Adam is {worst:.2e} from TF's step: the test cannot tell them apart"


# -- the engine, step for step -----------------------------------------------------------------------

#: step-1 bounds (README: measured 2.8e-5 / 3.4e-4 loss, 1.6e-6 / 7.2e-5 moving mean, 2.0e-6 /
#: 1.6e-5 moving variance, update drift 9.0e-3 / 1.7e-1, m 9.0e-5 / 3.4e-2, v 1.2e-4 / 4.4e-2;
#: SOE-Net's step 1 is at the floor set by TF's own float32 descriptors, 2.8e-4 from float64)
STEP1 = {"pn_vlad": dict(loss=1e-4, mean=1e-5, var=1e-4, drift=3e-2, m=5e-4, v=5e-4),
         "soe": dict(loss=1e-3, mean=5e-4, var=2e-4, drift=0.3, m=0.1, v=0.1)}


@pytest.mark.parametrize("method", ["pn_vlad", "soe"])
def test_the_engines_first_step_is_the_authors(method, tmp_path):
    eng = _engine(method, tmp_path)
    start = _TF(method, _load(method, "variables_0.npz"))
    tf1 = _TF(method, _load(method, "variables_1.npz"))
    tf_loss = float(_load(method, "steps.npz")["loss"][0])
    (loss,) = _steps(eng, method, 1)
    b = STEP1[method]
    assert abs(loss - tf_loss) / tf_loss < b["loss"], (loss, tf_loss)
    assert _statistics(eng, tf1, "running_mean") < b["mean"]
    assert _statistics(eng, tf1, "running_var") < b["var"]
    assert _update_drift(eng, tf1, start) < b["drift"]
    m, v = _moments(eng, tf1)
    assert m < b["m"] and v < b["v"], (m, v)
    assert int(tf1.arrays["Variable"]) == eng.step == 1
    assert eng.optimizer.param_groups[0]["beta1_power"] == float(tf1.arrays["beta1_power"])
    assert eng.optimizer.param_groups[0]["beta2_power"] == float(tf1.arrays["beta2_power"])


def test_pointnetvlads_tnets_average_the_biased_variance(tmp_path):
    """Negative control: PointNetVLAD's T-Nets fed the n/(n-1) variance (TF's fused kernel, as
    PCAN's and SOE-Net's tf_util) miss the fixture's moving variances by the factor's 8 %."""
    eng = _engine("pn_vlad", tmp_path, "model.backbone.tnet_moving_variance=unbiased")
    tf1 = _TF("pn_vlad", _load("pn_vlad", "variables_1.npz"))
    _steps(eng, "pn_vlad", 1)
    worst = _statistics(eng, tf1, "running_var")
    assert worst > 1e-2, f"the unbiased T-Net variance is {worst:.2e} from TF's: the test cannot tell"


#: over 20 steps the trajectories part at the float32 floor (README: per-step losses up to ~0.1
#: apart from step 10 in float64 as in float32; SOE-Net's step-20 update drift 9.2e-2, float64
#: control 9.5e-2; moving statistics 3.8e-3 / 3.5e-3; m 0.24, v 0.10, float64 0.54, 0.14)
LOSS_DRIFT = 0.25


@pytest.mark.parametrize("method", ["pn_vlad", "soe"])
def test_twenty_steps_follow_the_authors_losses(method, tmp_path):
    eng = _engine(method, tmp_path)
    tf_losses = _load(method, "steps.npz")["loss"].astype(np.float64)
    losses = np.asarray(_steps(eng, method, len(tf_losses)))
    assert np.abs(losses - tf_losses).max() < LOSS_DRIFT, np.c_[losses, tf_losses]
    if method == "soe":
        start = _TF(method, _load(method, "variables_0.npz"))
        tf20 = _TF(method, _load(method, "variables_20.npz"))
        assert _update_drift(eng, tf20, start) < 0.15
        assert _statistics(eng, tf20, "running_mean") < 1e-2
        assert _statistics(eng, tf20, "running_var") < 1e-2
        m, v = _moments(eng, tf20)
        assert m < 0.5 and v < 0.25, (m, v)
        assert eng.optimizer.param_groups[0]["beta1_power"] == float(tf20.arrays["beta1_power"])
