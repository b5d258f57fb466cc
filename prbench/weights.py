"""prbench weights files: a network's parameters and buffers, with where they came from.

A weights file is a `safetensors <https://huggingface.co/docs/safetensors>`_ file (no code runs
when it is read) holding the state dict of a :class:`prbench.models.PlaceRecognitionNet` and, in
its metadata, a JSON record::

    format          "prbench-weights", version 1
    method          the canonical method the weights are for ("soe")
    widths          the model keys the tensor shapes fix (dotted, e.g. "backbone.oe_widths"),
                    read from the shapes themselves (:func:`infer_widths`)
    profile         the profile the weights were made under (imported checkpoints: "paper")
    model           the full resolved model section they were built with
    source          where they came from: {"kind": "tensorflow", "files": [{name, sha256, bytes}],
                    "variables": {...}} for an import, {"kind": "run", "run_id": ...} for an export

The widths are what a weights file imposes on a model; the profile that evaluates them sets the
rest (points per cloud, the sampling of set abstractions), so imported paper-size weights can be
evaluated at the paper profile and cpu-size ones at the cpu profile
(:func:`prbench.models.build_model` with ``weights=``).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .errors import PrbenchError

FORMAT = "prbench-weights"
FORMAT_VERSION = 1
SUFFIX = ".safetensors"


class WeightsError(PrbenchError):
    """A weights file that cannot be read or does not fit the model it is given to."""


@dataclass
class Weights:
    path: Path | None
    state_dict: dict
    meta: dict
    sha256: str = ""

    @property
    def method(self) -> str:
        return str(self.meta.get("method", ""))

    @property
    def widths(self) -> dict:
        return dict(self.meta.get("widths") or {})

    def provenance(self) -> dict:
        """What a run or a table says about these weights: file, hash, method, source."""
        src = dict(self.meta.get("source") or {})
        out = {"file": str(self.path) if self.path else None, "sha256": self.sha256,
               "method": self.method, "source": src}
        return out

    def describe_source(self) -> str:
        """One line: ``TensorFlow checkpoint model.ckpt (sha256 1a2b3c4d…)`` or ``prbench run <id>``."""
        src = self.meta.get("source") or {}
        if src.get("kind") == "tensorflow":
            files = src.get("files") or []
            index = next((f for f in files if str(f.get("name", "")).endswith(".index")), files[0] if files else {})
            prefix = Path(str(src.get("checkpoint") or index.get("name", "?")))
            name = "/".join(prefix.parts[-2:])        # the release's folder says which model it is
            return f"TensorFlow checkpoint {name} (index sha256 {str(index.get('sha256', ''))[:12]})"
        if src.get("kind") == "run":
            return f"prbench run {src.get('run_id')} ({src.get('profile')}, seed {src.get('seed')})"
        return f"weights {self.path.name if self.path else '?'} (sha256 {self.sha256[:12]})"


def check_output(path: str | os.PathLike, force: bool = False) -> Path:
    """``--out FILE`` of ``prbench import``/``export``: a ``.safetensors`` name, not overwritten
    unless ``force``."""
    out = Path(path)
    if out.suffix != SUFFIX:
        raise WeightsError(f"--out {out}: a weights file is a {SUFFIX} file",
                           hint=f"for example --out {out.with_suffix(SUFFIX)}")
    if out.exists() and not force:
        raise WeightsError(f"--out {out} exists", hint="pass --force to overwrite it, or choose another name")
    return out


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            block = f.read(chunk)
            if not block:
                break
            h.update(block)
    return h.hexdigest()


def save_weights(path: str | os.PathLike, state_dict: Mapping[str, Any], meta: Mapping[str, Any]) -> str:
    """Write a weights file atomically; returns its SHA-256."""
    import torch
    from safetensors.torch import save

    from .atomic import atomic_open

    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in state_dict.items()
               if isinstance(v, torch.Tensor)}
    record = {"format": FORMAT, "version": FORMAT_VERSION, **dict(meta)}
    blob = save(tensors, metadata={"prbench": json.dumps(record, sort_keys=True)})
    path = Path(path)
    with atomic_open(path, "wb") as f:
        f.write(blob)
    return hashlib.sha256(blob).hexdigest()


def read_weights(path: str | os.PathLike) -> Weights:
    """A weights file, checked: a safetensors file with prbench's record."""
    path = Path(path)
    hint = "make one with prbench import (a TensorFlow checkpoint) or prbench export (a run)"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise WeightsError(f"weights file {path} does not exist", hint=hint) from None
    except OSError as e:
        raise WeightsError(f"cannot read weights file {path}: {e.strerror or e}") from None
    return parse_weights(data, path)


def parse_weights(data: bytes, path: Path | None = None) -> Weights:
    """A weights file's bytes, checked (``path`` names it in errors)."""
    from safetensors import SafetensorError
    from safetensors.torch import load

    hint = "make one with prbench import (a TensorFlow checkpoint) or prbench export (a run)"
    try:
        tensors = load(data)
        header_len = int.from_bytes(data[:8], "little")
        header = json.loads(data[8:8 + header_len])
        record = json.loads((header.get("__metadata__") or {}).get("prbench", "null"))
    except (SafetensorError, ValueError, UnicodeDecodeError, TypeError) as e:
        raise WeightsError(f"{path} is not a safetensors weights file ({type(e).__name__}: {e})",
                           hint=hint) from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise WeightsError(f"{path} is a safetensors file without prbench's record (format, method, widths)",
                           hint=hint)
    if int(record.get("version", 0)) != FORMAT_VERSION:
        raise WeightsError(f"{path} has weights format version {record.get('version')}; this prbench reads "
                           f"version {FORMAT_VERSION}", hint="use the prbench that wrote it")
    return Weights(path, tensors, record, hashlib.sha256(data).hexdigest())


# -- widths from shapes ---------------------------------------------------------------------------

def _outs(sd: Mapping[str, Any], pattern: str) -> list[int]:
    """Output widths of the dense layers whose weight key matches ``pattern`` (one group: the
    layer's index), in index order."""
    rx = re.compile(pattern)
    found = {}
    for k, v in sd.items():
        m = rx.fullmatch(k)
        if m:
            found[int(m.group(1))] = int(v.shape[0])
    if sorted(found) != list(range(len(found))):
        raise WeightsError(f"layers {pattern} are not numbered 0..n-1: {sorted(found)}")
    return [found[i] for i in range(len(found))]


def _pointnet_widths(sd) -> dict:
    convs = _outs(sd, r"backbone\.convs\.(\d+)\.dense\.weight")
    out = {"backbone.widths": convs[:-1], "local_dim": convs[-1],
           "backbone.input_transform": any(k.startswith("backbone.input_tnet.") for k in sd),
           "backbone.feature_transform": any(k.startswith("backbone.feature_tnet.") for k in sd)}
    tnet = "input_tnet" if out["backbone.input_transform"] else "feature_tnet"
    if out["backbone.input_transform"] or out["backbone.feature_transform"]:
        out["backbone.tnet_conv_widths"] = _outs(sd, rf"backbone\.{tnet}\.convs\.(\d+)\.dense\.weight")
        out["backbone.tnet_fc_widths"] = _outs(sd, rf"backbone\.{tnet}\.fcs\.(\d+)\.dense\.weight")
    return out


def _point_oe_widths(sd) -> dict:
    convs = _outs(sd, r"backbone\.convs\.(\d+)\.dense\.weight")
    return {"backbone.oe_widths": _outs(sd, r"backbone\.units\.(\d+)\.merge_z\.dense\.weight"),
            "backbone.conv_widths": convs[:-1], "local_dim": convs[-1]}


def _self_attention_widths(sd) -> dict:
    channels, inner = int(sd["attention.h.dense.weight"].shape[0]), int(sd["attention.f.dense.weight"].shape[0])
    if channels % inner:
        raise WeightsError(f"self-attention: {inner} query channels do not divide {channels}")
    return {"attention.reduction": channels // inner}


def _pcan_attention_widths(sd) -> dict:
    branches = sorted({int(m.group(1)) for k in sd
                       if (m := re.fullmatch(r"attention\.sa1\.branches\.(\d+)\.\d+\.dense\.weight", k))})
    return {"attention.mlps": [_outs(sd, rf"attention\.sa1\.branches\.{b}\.(\d+)\.dense\.weight") for b in branches],
            "attention.group_all_mlp": _outs(sd, r"attention\.sa2\.mlp\.(\d+)\.dense\.weight"),
            "attention.fp_mlps": [_outs(sd, r"attention\.fp2\.mlp\.(\d+)\.dense\.weight"),
                                  _outs(sd, r"attention\.fp1\.mlp\.(\d+)\.dense\.weight")]}


def _netvlad_widths(sd) -> dict:
    d, k = (int(s) for s in sd["aggregator.cluster_weights"].shape)
    return {"local_dim": d, "clusters": k}


def _loupe_head_widths(sd) -> dict:
    return {"output_dim": int(sd["head.hidden1_weights"].shape[1]),
            "gating": "head.gating.gating_weights" in sd}


#: block name -> the widths its parameters' shapes fix (blocks not listed: the profile's widths
#: must fit the file as they are)
WIDTHS = {
    ("backbone", "pointnet"): _pointnet_widths,
    ("backbone", "point_oe"): _point_oe_widths,
    ("attention", "self_attention"): _self_attention_widths,
    ("attention", "pcan_attention"): _pcan_attention_widths,
    ("aggregator", "netvlad"): _netvlad_widths,
    ("head", "loupe_head"): _loupe_head_widths,
}


def _block_name(model_cfg: Mapping, role: str) -> str | None:
    from .catalog import BLOCKS

    spec = model_cfg.get(role)
    if role == "head" and spec is None:
        spec = {"name": "loupe_head"}
    if spec is None:
        return None
    name = spec if isinstance(spec, str) else spec.get("name")
    try:
        return BLOCKS.canonical(str(name))
    except PrbenchError:
        return str(name)


def network_structure(card_data: Mapping) -> dict:
    """The block names of a card's network: what two methods must share for one's weights to
    serve the other (``soe`` and ``pn_vlad_soe`` differ only in the loss)."""
    model = card_data.get("model", {})
    return {role: _block_name(model, role) for role in ("backbone", "attention", "aggregator", "head")}


def infer_widths(state_dict: Mapping[str, Any], model_cfg: Mapping) -> dict:
    """The dotted model keys that ``state_dict``'s shapes fix, for the blocks of ``model_cfg``
    (a card's ``model:`` section) whose widths prbench knows (:data:`WIDTHS`)."""
    widths: dict = {}
    for role in ("backbone", "attention", "aggregator", "head"):
        fn = WIDTHS.get((role, _block_name(model_cfg, role)))
        if fn is None:
            continue
        try:
            got = fn(state_dict)
        except KeyError as e:
            raise WeightsError(f"the weights have no {e.args[0]} (the {role} of this method)") from None
        for k, v in got.items():
            if k in widths and widths[k] != v:
                raise WeightsError(f"the weights disagree on {k}: {widths[k]} and {v}")
            widths[k] = v
    return widths


def width_overrides(widths: Mapping[str, Any]) -> dict:
    """``widths`` as :func:`prbench.models.build_model` keyword overrides."""
    return {f"model.{k}": v for k, v in widths.items()}


def load_into(model, weights: Weights, where: str = "") -> None:
    """Load ``weights`` into ``model`` strictly: a missing, unexpected or misshapen tensor is a
    :class:`WeightsError` that lists them."""
    import torch

    own = model.state_dict()
    sd = weights.state_dict
    missing = [k for k in own if k not in sd and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in sd if k not in own]
    shapes = [f"{k}: file {tuple(sd[k].shape)}, model {tuple(own[k].shape)}"
              for k in own if k in sd and tuple(sd[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        for label, names in (("missing from the file", missing), ("not in the model", unexpected),
                             ("of another shape", shapes)):
            if names:
                parts.append(f"{len(names)} {label}: " + ", ".join(names[:12]) + (" ..." if len(names) > 12 else ""))
        raise WeightsError(f"weights {weights.path} do not fit {where or 'the model'}: " + "; ".join(parts),
                           hint="build the model of the method the weights are for (prbench weights "
                                "files record it), with the widths they record")
    with torch.no_grad():
        for k, v in own.items():
            if k in sd:
                v.copy_(sd[k].to(v.dtype))
