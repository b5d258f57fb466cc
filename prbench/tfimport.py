"""Import the authors' TensorFlow checkpoints (PointNetVLAD, PCAN, SOE-Net) as prbench weights.

The checkpoints are read without TensorFlow (:mod:`prbench.tfbundle`). Every model variable maps
onto one tensor of prbench's network, by the names the original code gives its layers:

=========================================  ===============================================
TF scope (under the model's own scope)     prbench
=========================================  ===============================================
``transform_net1/tconv<i>``, ``tfc<i>``     ``backbone.input_tnet.convs.<i-1>``, ``fcs.<i-1>``
``transform_net1/transform_XYZ``            ``backbone.input_tnet.transform`` (bias + I)
``transform_net2/...``, ``transform_feat``  ``backbone.feature_tnet...`` (bias + I)
``conv<i>``                                 ``backbone.convs.<i-1>``
``layer0_c<i>/conv0|1|2``                   ``backbone.units.<i>.merge_z|y|x`` (PointOE)
``attention_unit/conv_f|g|h``, ``gamma``    ``attention.f|g|h``, ``attention.gamma``
``layer1/conv<b>_<j>``                      ``attention.sa1.branches.<b>.<j>`` (PCAN)
``layer3/conv<j>``                          ``attention.sa2.mlp.<j>``
``fa_layer2/conv_<j>``, ``fa_layer3/...``   ``attention.fp2.mlp.<j>``, ``attention.fp1.mlp.<j>``
``fc1``, ``fc2``                            ``attention.fc1``, ``attention.fc2``
``cluster_weights``, ``cluster_weights2``   ``aggregator.*`` (loupe layouts kept)
``cluster_bn``                              ``aggregator.cluster_bn``
``hidden1_weights``, ``bn``                 ``head.hidden1_weights``, ``head.bn``
``gating_weights``, ``gating_bn``           ``head.gating.*``
=========================================  ===============================================

Layouts: a conv kernel ``[1, k, C_in, C_out]`` (or ``conv1d``'s ``[k, C_in, C_out]``, an FC's
``[C_in, C_out]``) is prbench's ``(C_out, k·C_in)`` weight (``kernel.reshape(-1, C_out).T``); the
T-Nets' transform bias gets the identity the graph adds to it; a batch norm's ``gamma``/``beta``
are its weight/bias and its running statistics are ``moving_mean``/``moving_variance`` (PCAN,
SOE-Net, loupe) or PointNetVLAD ``tf_util``'s ExponentialMovingAverage shadows of the batch
moments (``.../moments/Squeeze/ExponentialMovingAverage`` the mean, ``Squeeze_1`` the variance).
Optimiser state (Adam/Momentum slots, beta powers) and the step counter are ignored by rule and
counted; any other variable without a place, a parameter without a variable, or a shape that does
not fit is an error that lists the names.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from .errors import PrbenchError

class CheckpointImportError(PrbenchError):
    """A checkpoint that does not map onto the method's network."""


# -- what is ignored ---------------------------------------------------------------------------------

_OPTIMISER_SLOT = re.compile(r".*/(Adam|Adam_\d+|Momentum|RMSProp|RMSProp_\d+|Adagrad|Ftrl|Ftrl_\d+)$")
_OPTIMISER_VAR = re.compile(r"(.*/)?(beta1_power|beta2_power)(_\d+)?$")
_STEP_NAMES = re.compile(r"(.*/)?(Variable(_\d+)?|global_step|batch|step)$")


#: the rules, in the order the report lists them
IGNORE_RULES = ("optimiser slot", "optimiser state", "step counter")


def ignore_rule(name: str, dtype: Any, shape: tuple) -> str | None:
    """Why a checkpoint variable is not part of the network, or None if it should be."""
    if _OPTIMISER_SLOT.match(name):
        return "optimiser slot"
    if _OPTIMISER_VAR.match(name):
        return "optimiser state"
    if len(shape) == 0 and dtype is not None and np.dtype(dtype).kind in "iu" and _STEP_NAMES.match(name):
        return "step counter"
    return None


# -- name rules ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Layer:
    """A TF layer scope and the prbench module it fills."""

    prefix: str             # prbench module path ("backbone.convs.0")
    plain: bool = False     # a bare Dense (weight/bias on the module), not a DenseBN (.dense/.bn)
    identity: int = 0       # the T-Net transform: the graph adds I (k × k) to the bias


def _tnet(which: str, kind: str, m: re.Match) -> Layer:
    i = int(m.group(1)) - 1
    return Layer(f"backbone.{which}.{'convs' if kind == 'tconv' else 'fcs'}.{i}")


#: (regex on the layer scope, the Layer it fills); first match wins
LAYER_RULES: list[tuple[re.Pattern, Callable[[re.Match], Layer]]] = [
    (re.compile(r"transform_net1/tconv(\d+)"), lambda m: _tnet("input_tnet", "tconv", m)),
    (re.compile(r"transform_net1/tfc(\d+)"), lambda m: _tnet("input_tnet", "tfc", m)),
    (re.compile(r"transform_net1/transform_XYZ"), lambda m: Layer("backbone.input_tnet.transform", True, 3)),
    (re.compile(r"transform_net2/tconv(\d+)"), lambda m: _tnet("feature_tnet", "tconv", m)),
    (re.compile(r"transform_net2/tfc(\d+)"), lambda m: _tnet("feature_tnet", "tfc", m)),
    (re.compile(r"transform_net2/transform_feat"), lambda m: Layer("backbone.feature_tnet.transform", True, -1)),
    (re.compile(r"conv(\d+)"), lambda m: Layer(f"backbone.convs.{int(m.group(1)) - 1}")),
    (re.compile(r"layer0_c(\d+)/conv([012])"),
     lambda m: Layer(f"backbone.units.{int(m.group(1))}.merge_{'zyx'[int(m.group(2))]}")),
    (re.compile(r"attention_unit/conv_([fgh])"), lambda m: Layer(f"attention.{m.group(1)}")),
    (re.compile(r"layer1/conv(\d+)_(\d+)"), lambda m: Layer(f"attention.sa1.branches.{m.group(1)}.{m.group(2)}")),
    (re.compile(r"layer3/conv(\d+)"), lambda m: Layer(f"attention.sa2.mlp.{m.group(1)}")),
    (re.compile(r"fa_layer2/conv_(\d+)"), lambda m: Layer(f"attention.fp2.mlp.{m.group(1)}")),
    (re.compile(r"fa_layer3/conv_(\d+)"), lambda m: Layer(f"attention.fp1.mlp.{m.group(1)}")),
    (re.compile(r"fc1"), lambda m: Layer("attention.fc1")),
    (re.compile(r"fc2"), lambda m: Layer("attention.fc2", plain=True)),
]

#: loupe NetVLAD and its head, and the attention unit's scalar: kept in their TF layouts
RAW = {
    "cluster_weights": "aggregator.cluster_weights",
    "cluster_weights2": "aggregator.cluster_weights2",
    "hidden1_weights": "head.hidden1_weights",
    "gating_weights": "head.gating.gating_weights",
    "gating_biases": "head.gating.gating_biases",
    "attention_unit/gamma": "attention.gamma",
}
#: loupe's own batch norms (slim/contrib batch_norm: moving_mean, moving_variance)
RAW_BN = {"cluster_bn": "aggregator.cluster_bn", "bn": "head.bn", "gating_bn": "head.gating.gating_bn"}

_BN_LEAF = {"gamma": "weight", "beta": "bias", "moving_mean": "running_mean", "moving_variance": "running_var"}
_EMA = re.compile(r"(.+?)/bn/.*moments/(Squeeze|Squeeze_1)/ExponentialMovingAverage")


@dataclass
class Target:
    key: str                                 # prbench state-dict key
    convert: Callable[[np.ndarray], np.ndarray]
    kind: str                                # kernel | bias | bn | raw | transform-bias


def _kernel(a: np.ndarray) -> np.ndarray:
    if a.ndim < 2:
        raise ValueError(f"a kernel of rank {a.ndim}")
    return np.ascontiguousarray(a.reshape(-1, a.shape[-1]).T)


def _plus_identity(k: int) -> Callable[[np.ndarray], np.ndarray]:
    def f(a: np.ndarray) -> np.ndarray:
        kk = k if k > 0 else int(round(np.sqrt(a.size)))
        if kk * kk != a.size:
            raise ValueError(f"a transform bias of {a.size} values is not k x k")
        return a + np.eye(kk, dtype=a.dtype).reshape(-1)
    return f


def _same(a: np.ndarray) -> np.ndarray:
    return a


def target_of(name: str) -> Target | None:
    """Where the model variable ``name`` (relative to the model scope) goes, or None."""
    if name in RAW:
        return Target(RAW[name], _same, "raw")
    scope, _, leaf = name.rpartition("/")
    if scope in RAW_BN and leaf in _BN_LEAF:
        return Target(f"{RAW_BN[scope]}.{_BN_LEAF[leaf]}", _same, "bn")
    m = _EMA.fullmatch(name)
    if m:
        layer = _layer(m.group(1))
        if layer is None:
            return None
        stat = "running_mean" if m.group(2) == "Squeeze" else "running_var"
        return Target(f"{layer.prefix}.bn.{stat}", _same, "bn")
    if scope.endswith("/bn") and leaf in _BN_LEAF:
        layer = _layer(scope[:-3])
        return None if layer is None else Target(f"{layer.prefix}.bn.{_BN_LEAF[leaf]}", _same, "bn")
    if leaf in ("weights", "biases"):
        layer = _layer(scope)
        if layer is None:
            return None
        base = layer.prefix if layer.plain else f"{layer.prefix}.dense"
        if leaf == "weights":
            return Target(f"{base}.weight", _kernel, "kernel")
        if layer.identity:
            return Target(f"{base}.bias", _plus_identity(layer.identity), "transform-bias")
        return Target(f"{base}.bias", _same, "bias")
    return None


def _layer(scope: str) -> Layer | None:
    for rx, make in LAYER_RULES:
        m = rx.fullmatch(scope)
        if m:
            return make(m)
    return None


# -- the structure a checkpoint holds -------------------------------------------------------------

def model_scope(names: list[str]) -> str:
    """The scope the network's variables live under (``query_triplets/`` in all three releases):
    the one holding loupe's ``cluster_weights``."""
    found = sorted({n[: -len("cluster_weights")] for n in names if n == "cluster_weights"
                    or n.endswith("/cluster_weights")})
    return found[0] if found else ""       # a second copy elsewhere is reported as unmapped


def structure(names: list[str]) -> dict:
    """The backbone and attention a checkpoint's model variable names show."""
    backbone = ("point_oe" if any(re.match(r"layer0_c\d+/", n) for n in names) else
                "pointnet" if any(re.match(r"conv\d+/weights$", n) for n in names) else None)
    attention = ("self_attention" if any(n.startswith("attention_unit/") for n in names) else
                 "pcan_attention" if any(n.startswith(("layer1/", "fa_layer")) for n in names) else None)
    return {"backbone": backbone, "attention": attention,
            "netvlad": "cluster_weights" in names}


def methods_of_structure(found: Mapping) -> list[str]:
    """The registered methods whose network has the backbone and attention ``found``."""
    from .catalog import METHODS, load_card
    from .weights import network_structure

    out = []
    for name in METHODS.names():
        try:
            s = network_structure(load_card("methods", name).data)
        except PrbenchError:
            continue
        if s["backbone"] == found["backbone"] and s["attention"] == found["attention"] \
                and s["aggregator"] == "netvlad":
            out.append(name)
    return out


_DESCRIBE = {("pointnet", None): "PointNetVLAD", ("pointnet", "pcan_attention"): "PCAN",
             ("point_oe", "self_attention"): "SOE-Net", ("pointnet", "self_attention"): "PN_VLAD-S",
             ("point_oe", None): "PN_VLAD-OE"}


# -- import -----------------------------------------------------------------------------------------

@dataclass
class ImportReport:
    checkpoint: Path
    method: str
    mapped: int = 0
    ignored: dict[str, list[str]] = field(default_factory=dict)   # rule -> variable names
    widths: dict = field(default_factory=dict)
    parameters: int = 0
    files: list[dict] = field(default_factory=list)
    scope: str = ""
    model: dict = field(default_factory=dict)     # the resolved model section the weights fit
    out: Path | None = None
    sha256: str = ""

    def lines(self, *, all_ignored: bool = True) -> list[str]:
        out = [f"checkpoint {self.checkpoint} ({', '.join(f['name'] for f in self.files)})",
               f"method {self.method}: {self.mapped} variables mapped under {self.scope or '(no scope)'}, "
               f"{self.parameters:,} trainable parameters",
               "widths: " + ", ".join(f"{k} {v}" for k, v in self.widths.items())]
        total = sum(len(v) for v in self.ignored.values())
        out.append(f"ignored {total} variable{'s' if total != 1 else ''}"
                   + (": " + ", ".join(f"{len(v)} {k}" for k, v in self.ignored.items()) if total else ""))
        if all_ignored:
            for rule, names in self.ignored.items():
                for n in names:
                    out.append(f"  ignored ({rule}): {n}")
        if self.out is not None:
            out.append(f"wrote {self.out} (sha256 {self.sha256[:16]})")
        return out


def map_checkpoint(tensors: Mapping[str, np.ndarray], method: str, *, where: str = "the checkpoint",
                   dtypes: Mapping[str, Any] | None = None) -> tuple[dict, ImportReport]:
    """``tensors`` (TF name -> array) as a prbench state dict for ``method``, checked against the
    network built with the widths the shapes show. Returns (state dict of torch tensors, report)."""
    import torch

    from .catalog import METHODS, load_card
    from .models import build_model
    from .weights import infer_widths, network_structure, width_overrides

    method = METHODS.canonical(method)
    card = load_card("methods", method).data
    report = ImportReport(Path(where), method)

    model_names, ignored = [], {}
    for name, arr in tensors.items():
        rule = ignore_rule(name, (dtypes or {}).get(name, arr.dtype), tuple(arr.shape))
        if rule is not None:
            ignored.setdefault(rule, []).append(name)
        else:
            model_names.append(name)
    report.ignored = {rule: sorted(ignored[rule]) for rule in IGNORE_RULES if rule in ignored}
    scope = model_scope(model_names)
    report.scope = scope.rstrip("/")
    if not any(n == "cluster_weights" or n.endswith("/cluster_weights") for n in model_names):
        raise CheckpointImportError(f"{where} holds no loupe NetVLAD (no cluster_weights variable): it is not a "
                           f"checkpoint of PointNetVLAD, PCAN or SOE-Net",
                           hint="prbench imports the checkpoints these authors release; "
                                f"its {len(model_names)} model variables begin {', '.join(sorted(model_names)[:5])}")
    outside = sorted(n for n in model_names if not n.startswith(scope))
    relative = {n[len(scope):]: n for n in model_names if n.startswith(scope)}

    found = structure(list(relative))
    want = network_structure(card)
    if (found["backbone"], found["attention"]) != (want["backbone"], want["attention"]):
        label = _DESCRIBE.get((found["backbone"], found["attention"]),
                              f"backbone {found['backbone']}, attention {found['attention']}")
        fits = methods_of_structure(found)
        raise CheckpointImportError(
            f"{where} is a {label} checkpoint (backbone {found['backbone']}, attention "
            f"{found['attention']}), not one of {method} (backbone {want['backbone']}, attention "
            f"{want['attention']})",
            hint=(f"pass --method {' or --method '.join(fits)}" if fits else
                  "no registered method has this structure"))

    state, unmapped, targets = {}, list(outside), {}
    for rel, full in sorted(relative.items()):
        t = target_of(rel)
        if t is None:
            unmapped.append(full)
            continue
        if t.key in targets:
            raise CheckpointImportError(f"{where}: {full} and {targets[t.key]} both map to {t.key}")
        targets[t.key] = full
        try:
            state[t.key] = torch.from_numpy(np.array(t.convert(np.asarray(tensors[full])), dtype=np.float32))
        except ValueError as e:
            raise CheckpointImportError(f"{where}: {full} {tuple(tensors[full].shape)}: {e}") from None
    if unmapped:
        raise CheckpointImportError(f"{where}: {len(unmapped)} variable{'s' if len(unmapped) != 1 else ''} without a "
                           f"place in {method}'s network: " + ", ".join(unmapped[:20])
                           + (" ..." if len(unmapped) > 20 else ""),
                           hint="the checkpoint is of another model (or a modified one); prbench maps the "
                                "released PointNetVLAD, PCAN and SOE-Net graphs")
    try:
        widths = infer_widths(state, card["model"])
    except PrbenchError as e:
        raise CheckpointImportError(f"{where}: {e.message}") from None
    report.widths = widths
    with torch.device("meta"):
        model = build_model(method, "paper", **width_overrides(widths))
    own = model.state_dict()
    missing = [k for k in own if k not in state and not k.endswith("num_batches_tracked")]
    extra = [f"{targets[k]} -> {k}" for k in state if k not in own]
    shapes = [f"{targets[k]} {tuple(v.shape)} -> {k} {tuple(own[k].shape)}"
              for k, v in state.items() if k in own and tuple(v.shape) != tuple(own[k].shape)]
    problems = []
    for label, names in (("parameters of the network without a variable", missing),
                         ("variables the network has no parameter for", extra),
                         ("shapes that do not fit", shapes)):
        if names:
            problems.append(f"{len(names)} {label}: " + ", ".join(names[:12]) + (" ..." if len(names) > 12 else ""))
    if problems:
        raise CheckpointImportError(f"{where} does not map onto {method} with widths "
                           f"{', '.join(f'{k}={v}' for k, v in widths.items())}:\n  " + "\n  ".join(problems),
                           hint="a truncated or modified checkpoint, or one of another method")
    for k, v in own.items():          # the buffers TF has no variable for (num_batches_tracked)
        if k not in state:
            state[k] = torch.zeros(v.shape, dtype=v.dtype)
    report.mapped = len(targets)
    report.model = model.card["model"]
    report.parameters = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return state, report


def import_checkpoint(checkpoint: str | Path, method: str, out: str | Path | None = None) -> ImportReport:
    """Read a TF V2 checkpoint, map it onto ``method``'s network and (with ``out``) write a prbench
    weights file with its provenance. Nothing is written unless every variable maps."""
    from .tfbundle import TensorBundle
    from .weights import file_sha256, save_weights

    bundle = TensorBundle(checkpoint)
    tensors = bundle.read_all()
    dtypes = {n: e.dtype for n, e in bundle.entries.items()}
    state, report = map_checkpoint(tensors, method, where=str(bundle.prefix), dtypes=dtypes)
    report.checkpoint = bundle.prefix
    report.files = [{"name": f.name, "sha256": file_sha256(f), "bytes": f.stat().st_size}
                    for f in bundle.files()]
    if out is None:
        return report
    meta = {
        "method": report.method,
        "widths": report.widths,
        "profile": "paper",
        "model": report.model,
        "parameters": report.parameters,
        "source": {"kind": "tensorflow", "checkpoint": str(bundle.prefix), "files": report.files,
                   "scope": report.scope,
                   "variables": {"mapped": report.mapped,
                                 "ignored": {k: len(v) for k, v in report.ignored.items()}}},
    }
    report.out = Path(out)
    report.sha256 = save_weights(out, state, meta)
    return report


# -- the other way (tests, benchmarks): a prbench state dict under the authors' names ----------------

def to_tensorflow(state_dict: Mapping[str, Any], like: Mapping[str, tuple]) -> dict[str, np.ndarray]:
    """The TF variables named in ``like`` (TF name -> a shape of the same rank and kernel taps, e.g.
    from a checkpoint at other widths) filled from ``state_dict``: the inverse of the import's
    layouts. Ignored variables of ``like`` (optimiser state, the step) are left out."""
    names = list(like)
    scope = model_scope([n for n in names if ignore_rule(n, np.float32, tuple(like[n])) is None])
    out = {}
    for name, shape in like.items():
        if ignore_rule(name, np.float32, tuple(shape)) is not None or not name.startswith(scope):
            continue
        t = target_of(name[len(scope):])
        if t is None:
            raise KeyError(name)
        v = np.asarray(state_dict[t.key].detach().cpu().numpy() if hasattr(state_dict[t.key], "detach")
                       else state_dict[t.key], dtype=np.float32)
        if t.kind == "kernel":
            lead = tuple(shape[:-2])                  # (1, k), (k,) or () before (C_in, C_out)
            taps = int(np.prod(lead)) if lead else 1
            c_out, flat = v.shape
            v = np.ascontiguousarray(v.T).reshape(*lead, flat // taps, c_out)
        elif t.kind == "transform-bias":
            k = int(round(np.sqrt(v.size)))
            v = v - np.eye(k, dtype=v.dtype).reshape(-1)
        out[name] = np.ascontiguousarray(v)
    return out
