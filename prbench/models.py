"""One model class for every method, built from a method card.

``PlaceRecognitionNet`` is backbone → [attention] → aggregator → head → L2 normalisation, each
part a block from :data:`prbench.catalog.BLOCKS` named in the card's ``model:`` section::

    model:
      num_points: 4096      # points per cloud the recipe feeds (the data pipeline's business)
      local_dim: 1024       # per-point feature width: the backbone's output, NetVLAD's D
      clusters: 64          # NetVLAD K
      output_dim: 256       # the descriptor D
      gating: true          # context gating in the head
      backbone: {name: point_oe, radii: [0.1, 0.1, 0.25, 0.5], ...}
      attention: {name: self_attention}          # or null
      aggregator: {name: netvlad}
      head: {name: loupe_head}

The common keys reach the blocks as keyword arguments (backbone ``out_dim = local_dim``; attention
``channels = local_dim``; aggregator ``feature_dim = local_dim, clusters``; head ``in_dim`` (the
aggregator's output), ``out_dim = output_dim, clusters, gating``); every other key of a block's
mapping is passed as is, and a key the block does not take is refused with the valid ones.

>>> import prbench
>>> model = prbench.build_model("soe")                       # doctest: +SKIP
>>> model(torch.rand(2, 4096, 3) * 2 - 1).shape               # doctest: +SKIP
torch.Size([2, 256])
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

import torch
import torch.nn as nn

from . import nn as _blocks  # noqa: F401  (registers the built-in blocks)
from .cards import Card, apply_overrides
from .catalog import load_card
from .errors import CardError, PrbenchError, UnknownNameError
from .nn.layers import BatchNorm, l2_normalize
from .catalog import BLOCKS
from .specs import keyword_parameters

__all__ = ["PlaceRecognitionNet", "build_model", "count_parameters", "resolve_card"]

#: the common ``model:`` keys every method card has (profiles scale them)
COMMON_KEYS = ("num_points", "local_dim", "clusters", "output_dim", "gating")


class PlaceRecognitionNet(nn.Module):
    """``(B, N, 3)`` points -> ``(B, D)`` L2-normalised global descriptors.

    ``card``: the resolved method card (a dict) the model was built from; ``embed_dim``: D.
    """

    def __init__(self, backbone: nn.Module, aggregator: nn.Module, head: nn.Module,
                 attention: nn.Module | None = None, *, card: Mapping | None = None):
        super().__init__()
        self.backbone = backbone
        self.attention = attention
        self.aggregator = aggregator
        self.head = head
        self.embed_dim = int(getattr(head, "out_dim"))
        self.card: dict = copy.deepcopy(dict(card)) if card is not None else {}

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.dim() != 3 or points.shape[-1] != 3 or points.shape[1] < 1:
            raise PrbenchError(f"{type(self).__name__} expects points of shape (B, N, 3), "
                               f"got {tuple(points.shape)}")
        param = next(self.parameters(), None)
        if param is not None and points.dtype != param.dtype:
            points = points.to(param.dtype)
        features = self.backbone(points)
        weights = None
        if self.attention is not None:
            features, weights = self.attention(points, features)
        descriptor = self.head(self.aggregator(features, weights))
        return l2_normalize(descriptor, dim=1)

    def batch_norms(self, scheduled: bool | None = None) -> list[BatchNorm]:
        """The TF batch norms (all, or only those the ``bn_decay`` schedule drives / does not)."""
        return [m for m in self.modules() if isinstance(m, BatchNorm)
                and (scheduled is None or m.scheduled == scheduled)]

    def set_bn_decay(self, decay: float) -> None:
        """Set the running-average decay of the batch norms the TF code drives with the scheduled
        ``bn_decay`` (tf_util's: T-Nets, OE units, PointNet++ layers): ``momentum = 1 − decay``.
        The loupe NetVLAD batch norms keep TF's default 0.999 and PCAN's attention map tf_util's
        default 0.9, as in the originals."""
        decay = float(decay)
        if not 0.0 <= decay <= 1.0:
            raise PrbenchError(f"bn_decay must be in [0, 1], got {decay}")
        for m in self.batch_norms(scheduled=True):
            m.momentum = 1.0 - decay

    def extra_repr(self) -> str:
        name = self.card.get("name")
        return f"method={name!r}, embed_dim={self.embed_dim}" if name else f"embed_dim={self.embed_dim}"


# -- cards ----------------------------------------------------------------------------------------

def _override_items(overrides: Mapping[str, Any]) -> list[tuple[list[str], Any]]:
    items = []
    for key, value in overrides.items():
        if value is None:                      # an unset option never clobbers a card default
            continue
        parts = [p for p in str(key).split(".")]
        if parts and parts[0] == "model":
            parts = parts[1:]
        if not parts or any(not p for p in parts):
            raise CardError(f"build_model: override key {key!r} is not a dotted key of the model section",
                            hint="for example output_dim=128 or **{'model.backbone.radii': [0.1, 0.2]}")
        items.append((["model", *parts], value))
    return items


def resolve_card(method: Any, profile: str | None = "paper", **overrides: Any) -> dict:
    """The resolved method card (a dict) for ``method`` with ``profile`` and model ``overrides``.

    ``method``: a registered name or alias (resolved with :func:`prbench.cards.load_card` under
    ``profile``), a :class:`~prbench.cards.Card` or a resolved card dict (taken as they are: their
    profile was applied when they were loaded; ``profile`` is then ignored).
    """
    if isinstance(method, str):
        data = load_card("methods", method, profile=profile).data
        where = f"method card {data.get('name', method)!r}"
    elif isinstance(method, Card):
        data, where = method.data, f"method card {method.name!r} ({method.path})"
    elif isinstance(method, Mapping):
        data, where = dict(method), f"method card {method.get('name', '(a dict)')!r}"
    else:
        raise PrbenchError(f"build_model: method must be a name, a Card or a card dict, not "
                           f"{type(method).__name__}")
    if not isinstance(data.get("model"), Mapping):
        raise CardError(f"{where} has no model: section", hint="see methods/_base.yaml")
    items = _override_items(overrides)
    return apply_overrides(copy.deepcopy(data), items, what=where) if items else copy.deepcopy(data)


def _block(role: str, spec: Any, context: dict, where: str) -> nn.Module:
    """Build the block of ``model.<role>`` from its ``{name, **params}`` mapping."""
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, Mapping) or "name" not in spec:
        raise CardError(f"{where}: model.{role} must be a mapping with a name, e.g. "
                        f"{{name: netvlad}}, not {spec!r}")
    params = {k: v for k, v in spec.items() if k != "name" and v is not None}
    cls = BLOCKS.get(str(spec["name"]))
    valid = keyword_parameters(cls)
    if valid is not None:
        for k in params:
            if k in context:
                raise CardError(f"{where}: model.{role}.{k} is set from the card's common keys",
                                hint=f"set model.{_CONTEXT_SOURCE.get(k, k)} instead")
            if k not in valid:
                raise UnknownNameError("key", f"model.{role}.{k}",
                                       [f"model.{role}.{v}" for v in valid if v not in context],
                                       where=f"in {where} (block {spec['name']!r})")
        context = {k: v for k, v in context.items() if k in valid}
    try:
        return cls(**context, **params)
    except (TypeError, ValueError) as e:
        raise CardError(f"{where}: cannot build model.{role} ({spec['name']!r}): {e}") from None


_CONTEXT_SOURCE = {"out_dim": "local_dim / output_dim", "channels": "local_dim",
                   "feature_dim": "local_dim", "clusters": "clusters", "gating": "gating",
                   "in_dim": "local_dim and clusters"}


def build_model(method: Any = None, profile: str | None = "paper", *, weights: Any = None,
                **overrides: Any) -> PlaceRecognitionNet:
    """A :class:`PlaceRecognitionNet` for ``method`` (a name/alias, a Card, or a resolved card dict).

    ``weights``: a prbench weights file (``prbench import`` of the authors' TensorFlow checkpoint,
    ``prbench export`` of a run) or a loaded :class:`prbench.weights.Weights`: the network is
    built with the widths the file records (its tensor shapes) over ``profile``'s card (points,
    sampling), and the weights are loaded into it strictly, in eval mode. ``method`` may then be
    left out (the file names it); a method of another network is refused.

    ``profile`` (``paper``, ``cpu``, ``smoke``, from ``methods/_profiles.yaml``) applies to names
    only. ``overrides`` are dotted keys of the card's ``model:`` section, as keyword arguments:
    ``build_model("soe", output_dim=128)``, ``build_model("soe", **{"model.output_dim": 128})`` or
    ``build_model("soe", **{"backbone.radii": [0.1, 0.1, 0.2, 0.4]})``; ``None`` values are
    ignored, and an unknown key or a value of the wrong type is a
    :class:`~prbench.errors.CardError` naming the valid keys.
    """
    if weights is not None:
        return _build_with_weights(method, profile, weights, overrides)
    if method is None:
        raise PrbenchError("build_model: name a method (or pass weights=, whose file names one)")
    card = resolve_card(method, profile, **overrides)
    where = f"method card {card.get('name', '(a dict)')!r}"
    model_cfg = card["model"]
    if model_cfg.get("class"):
        return _model_class(card, where)
    missing = [k for k in ("local_dim", "clusters", "output_dim", "backbone", "aggregator")
               if model_cfg.get(k) is None]
    if missing:
        raise CardError(f"{where}: model.{', model.'.join(missing)} not set",
                        hint="every method card needs them (see methods/_base.yaml)")
    local_dim, clusters = int(model_cfg["local_dim"]), int(model_cfg["clusters"])
    output_dim, gating = int(model_cfg["output_dim"]), bool(model_cfg.get("gating", True))
    backbone = _block("backbone", model_cfg["backbone"], {"out_dim": local_dim}, where)
    attention = None
    if model_cfg.get("attention") is not None:
        attention = _block("attention", model_cfg["attention"], {"channels": local_dim}, where)
    aggregator = _block("aggregator", model_cfg["aggregator"],
                        {"feature_dim": local_dim, "clusters": clusters}, where)
    head_spec = model_cfg.get("head") or {"name": "loupe_head"}
    head = _block("head", head_spec, {"in_dim": int(getattr(aggregator, "out_dim")),
                                      "out_dim": output_dim, "clusters": clusters,
                                      "gating": gating}, where)
    return PlaceRecognitionNet(backbone, aggregator, head, attention, card=card)


def _build_with_weights(method: Any, profile: str | None, weights: Any, overrides: Mapping[str, Any]):
    from .weights import Weights, load_into, read_weights, width_overrides

    w = weights if isinstance(weights, Weights) else read_weights(weights)
    if method is None:
        method = w.method
    card = resolve_card(method, profile)
    name = card.get("name")
    if isinstance(method, str) and name != w.method:
        from .weights import network_structure

        mine, theirs = network_structure(card), network_structure(resolve_card(w.method, profile))
        if mine != theirs:
            raise PrbenchError(f"weights {w.path} are for {w.method}, whose network differs from {name}'s "
                               f"({theirs} against {mine})", hint=f"build_model({w.method!r}, weights=...)")
    clash = {k.removeprefix("model."): v for k, v in overrides.items()
             if v is not None and k.removeprefix("model.") in w.widths and v != w.widths[k.removeprefix("model.")]}
    if clash:
        fixed = ", ".join(f"{k}={w.widths[k]}" for k in sorted(clash))
        raise PrbenchError(f"build_model: {', '.join(sorted(clash))} are fixed by the weights {w.path} ({fixed})",
                           hint="leave them out: the weights' shapes decide them")
    merged = {**width_overrides(w.widths), **{k if k.startswith("model.") else f"model.{k}": v
                                              for k, v in overrides.items()}}
    model = build_model(card, None, **merged)
    load_into(model, w, where=f"{name} ({profile or 'as written'})")
    model.weights_provenance = w.provenance()
    return model.eval()


#: the block keys of the common model, which a card with its own ``model.class`` leaves unset
_BLOCK_KEYS = ("backbone", "attention", "aggregator", "head")


def import_object(path: str, what: str):
    """``package.module:Name`` (or ``package.module.Name``) -> the object, with a clear error."""
    import importlib

    mod_name, sep, attr = str(path).partition(":")
    if not sep:
        mod_name, _, attr = str(path).rpartition(".")
    if not mod_name or not attr:
        raise CardError(f"{what}: {path!r} is not an import path", hint="write it as package.module:ClassName")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as e:
        raise CardError(f"{what}: cannot import {mod_name!r} ({e})",
                        hint="install the plugin that provides it, or fix the module path") from None
    try:
        obj = module
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise CardError(f"{what}: module {mod_name!r} has no {attr!r}") from None
    return obj


def _model_class(card: dict, where: str) -> nn.Module:
    """A method card whose ``model.class`` names its own model class (a plugin's).

    The class is called with the card's ``model:`` keys as keyword arguments (the common keys
    ``num_points``, ``local_dim``, ``clusters``, ``output_dim``, ``gating`` and its own ones; the
    common model's block keys are dropped when unset) and must return an ``nn.Module`` mapping
    ``(B, N, 3)`` points to ``(B, output_dim)`` L2-normalised descriptors. ``batch_norms()`` and
    ``set_bn_decay()`` are optional (the engine uses them when present)."""
    model_cfg = dict(card["model"])
    cls = import_object(model_cfg.pop("class"), f"{where}: model.class")
    if not (isinstance(cls, type) and issubclass(cls, nn.Module)):
        raise CardError(f"{where}: model.class {card['model']['class']!r} is not a torch.nn.Module subclass")
    takes_any = keyword_parameters(cls) is None
    valid = keyword_parameters(cls, named=True) or []
    # the common keys and the block keys (from the base card) that the class does not take are the
    # common model's business, not an error
    kwargs = {k: v for k, v in model_cfg.items()
              if k in valid or (k not in COMMON_KEYS and k not in _BLOCK_KEYS)
              or (takes_any and k in COMMON_KEYS)}
    if not takes_any:
        for k in kwargs:
            if k not in valid:
                raise UnknownNameError("key", f"model.{k}", [f"model.{v}" for v in valid],
                                       where=f"in {where} (model.class {cls.__name__})")
    try:
        model = cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise CardError(f"{where}: cannot build model.class {cls.__name__}: {e}") from None
    model.card = copy.deepcopy(card)
    if not hasattr(model, "embed_dim"):
        model.embed_dim = int(model_cfg.get("output_dim") or 0)
    return model


def count_parameters(method: Any, profile: str | None = "paper", **overrides: Any) -> int:
    """Trainable parameters of ``method`` under ``profile``, counted as the TF originals count their
    trainable variables (``tf.trainable_variables()``).

    Every TF trainable variable has exactly one parameter of the same size here: conv/FC weights
    and biases (also the biases in front of a batch norm), batch-norm β and γ, the loupe NetVLAD
    weights (``cluster_weights``, ``cluster_weights2``, ``hidden1_weights``, ``gating_weights``)
    and the self-attention γ; running means/variances are buffers, as TF's moving averages are not
    trainable. The count is ``Σ numel`` over ``requires_grad`` parameters, built on the meta
    device (no memory, no initialisation cost). Paper profile: PointNetVLAD 19,784,393
    (19.78 M), SOE-Net 19,398,209 (19.40 M).
    """
    try:
        with torch.device("meta"):
            model = build_model(method, profile, **overrides)
    except PrbenchError:
        raise
    except Exception:  # noqa: BLE001 - a plugin block that cannot be built on the meta device
        model = build_model(method, profile, **overrides)
    return sum(p.numel() for p in model.parameters() if p.requires_grad)

