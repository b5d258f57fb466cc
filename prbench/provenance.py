"""The code a run's numbers come from, as its identity records it.

prbench's own code enters a run identity as a declared version (:data:`prbench.store.NUMERICS_VERSION`,
guarded by golden digests), not as the bytes of its files. A plugin cannot be asked to keep
digests, so its code enters by content: :func:`plugin_code` finds every package outside prbench
that a card's model (its blocks, or its own ``model.class``), loss and miner come from, and records
its distribution (name and version, where it is installed as one) and a hash of its Python source.
Editing a plugin's block or loss gives its runs a new identity; a run of built-ins records nothing
here, so an installed plugin never re-keys the runs that do not use it.

How a run computes enters its identity too (:func:`execution`: the device, the CPU threads, the
numeric platform of the kernels, torch), and what it ran on is kept beside it in the manifest
(:func:`environment`); :func:`describe_execution` and :func:`describe_run_execution` say it in
words for ``prbench runs`` and the tables' captions.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import platform
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

from . import __version__
from .plugins import NOT_PLUGINS  # prbench's own code (the numerics version covers it) and the platform's


def _target(spec: Any, registry) -> Any:
    """What a loss or miner spec builds: the registered object, or the object given in its place."""
    name = getattr(spec, "name", None)
    return registry.get(name) if isinstance(name, str) else spec


_PACKAGES: dict[str, frozenset[str]] = {}


def _packages_of(card, loss: Any = None, miner: Any = None) -> frozenset[str]:
    """The top-level packages outside prbench that define the card's network modules, its loss and
    its miner (``loss``/``miner``: the calls they were resolved to, else resolved here); found once
    per process and card (model, loss and train sections)."""
    key = json.dumps({k: card.data.get(k) for k in ("model", "loss", "train")}, sort_keys=True, default=str)
    if key not in _PACKAGES:
        import torch

        from .catalog import LOSSES, MINERS
        from .models import build_model
        from .train import loss_spec, miner_spec

        with torch.device("meta"):           # no memory, no initialisation
            model = build_model(card.data, None)
        mods = {type(m).__module__ for m in model.modules()}
        loss = loss if loss is not None else loss_spec(card)
        miner = miner if miner is not None else miner_spec(card)
        for obj in (_target(loss, LOSSES), _target(miner, MINERS)):
            mods.add(getattr(obj, "__module__", None) or type(obj).__module__)
        _PACKAGES[key] = frozenset(m.split(".")[0] for m in mods if m) - NOT_PLUGINS
    return _PACKAGES[key]


def _sources(top: str) -> list[tuple[str, Path]]:
    """Every Python file of the package (or the single module) ``top``, with its relative name."""
    mod = sys.modules.get(top)
    try:
        spec = getattr(mod, "__spec__", None) or importlib.util.find_spec(top)
    except (ImportError, ValueError):    # e.g. __main__ of a script has no spec
        spec = None
    if spec is not None and spec.submodule_search_locations:
        return sorted((f.relative_to(loc).as_posix(), f)
                      for loc in spec.submodule_search_locations for f in Path(loc).rglob("*.py"))
    origin = getattr(spec, "origin", None) or getattr(mod, "__file__", None)
    return [(Path(origin).name, Path(origin))] if origin and os.path.isfile(origin) else []


@lru_cache(maxsize=None)
def package_record(top: str) -> dict:
    """A package's part of an identity: its distribution and the SHA-256 of its Python files (their
    relative paths and bytes), read once per process, as close as can be to the code it imported."""
    files = _sources(top)
    h = hashlib.sha256()
    for rel, path in files:
        try:
            data = path.read_bytes()
        except OSError:
            data = b"<unreadable>"
        h.update(rel.encode() + b"\0" + data + b"\0")
    out = {"source": h.hexdigest()[:16] if files else "not found"}
    dist = _distribution(top)
    if dist:
        out["distribution"] = dist
    return out


def _distribution(top: str) -> str | None:
    """``name version`` of the installed distribution that holds ``top``: from its file list, or,
    for an editable install (which lists no package), from its prbench entry points."""
    from importlib import metadata

    try:
        names = list(metadata.packages_distributions().get(top) or [])
        names += [d.metadata["Name"] for d in metadata.distributions()
                  if any(ep.group.startswith("prbench") and ep.value.split(":")[0].split(".")[0] == top
                         for ep in d.entry_points)]
    except Exception:                    # a broken environment: the source hash still counts
        names = []
    for name in names:
        try:
            return f"{name} {metadata.version(name)}"
        except metadata.PackageNotFoundError:
            continue
    return None


def plugin_code(card, loss: Any = None, miner: Any = None) -> dict[str, dict]:
    """``{package: package_record(package)}`` for every package outside prbench that the card's
    model, loss and miner come from (``loss``, ``miner``: as :func:`prbench.experiment.experiment`
    resolved them); empty for a card of built-ins."""
    return {top: package_record(top) for top in sorted(_packages_of(card, loss, miner))}


def describe(plugins: dict | None) -> str:
    """The plugin code of an identity in words (``prbench runs --show``)."""
    if not plugins:
        return "none"
    return "; ".join(f"{top} ({rec.get('distribution') or 'not an installed distribution'}, source "
                     f"{rec.get('source')})" for top, rec in sorted(plugins.items()))


__all__ = ["NOT_PLUGINS", "plugin_code", "package_record", "describe"]


# -- how a run computes ----------------------------------------------------------------------------

def environment(device: str | None = None) -> dict:
    env = {"python": platform.python_version(), "platform": platform.platform(),
           "machine": platform.machine(), "cpu_count": os.cpu_count(), "prbench": __version__}
    if "torch" in sys.modules or device:
        import torch

        from .numerics import fingerprint

        env["torch"] = torch.__version__
        env["threads"] = torch.get_num_threads()
        env["numerics"] = fingerprint()
    if device:
        from .embed import resolve_device

        dev = resolve_device(device)
        env["device"] = str(dev)                         # "auto" says nothing of where it ran
        if dev.type == "cuda":                           # the GPU it ran on, not GPU 0
            env["gpu"] = torch.cuda.get_device_name(dev)
    return env


def execution(device: str | None = None, threads: int | None = None) -> dict:
    """How a training run computes, as far as it changes the numbers: the device kind, on a CPU
    the intra-op thread count (the reduction order of every summed kernel follows it: the same
    seed on 1 and 2 threads gives another trajectory, ``tests/test_store.py``) and the numeric
    platform of its kernels (:func:`prbench.numerics.identity_part`: mode, ATen's capability, the
    kernel probe) and a float32 matmul precision other than the default, on CUDA the GPU model
    and :func:`prbench.cuda_mode.record` (the CUDA build, the matmul precision, cuDNN's TF32, the
    determinism mode), and the torch version. Part of the run identity, so a run made another way
    is never reused as the one asked for. ``threads``: the count the command set (torch's now, if
    None)."""
    import torch

    from . import cuda_mode
    from .embed import resolve_device
    from .numerics import identity_part

    dev = resolve_device(device)
    out: dict = {"device": dev.type, "torch": torch.__version__.split("+")[0]}
    if dev.type == "cpu":
        out["threads"] = int(threads) if threads is not None else torch.get_num_threads()
        out["numerics"] = identity_part()
        out.update(cuda_mode.cpu_record())
    elif dev.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(dev)
        out.update(cuda_mode.record(dev))
    return out


def describe_execution(ex: dict | None) -> str:
    """A run identity's ``execution`` in words: ``cpu x1 thread, torch 2.13.0, numerics portable
    (ATen AVX2, kernel probe 1a2b3c4d5e)``; what ``prbench runs`` and the tables' captions print."""
    if not ex:
        return "not in its identity (older run)"
    where = ex.get("device", "?")
    if "threads" in ex:
        where += f" x{ex['threads']} thread{'s' if ex['threads'] != 1 else ''}"
    if ex.get("gpu"):
        where += f" ({ex['gpu']})"
    where += f", torch {ex.get('torch', '?')}"
    num = ex.get("numerics")
    if num:
        where += f", numerics {num.get('mode', '?')} (ATen {num.get('aten', '?')}, kernel probe {num.get('probe', '?')})"
    elif ex.get("device") == "cpu":
        where += ", numerics not recorded (older run)"
    if ex.get("device") == "cuda":
        from .cuda_mode import describe

        where += describe(ex)
    elif ex.get("matmul_precision"):
        where += f", float32 matmul {ex['matmul_precision']}"
    return where


def describe_run_execution(run) -> str:
    """What a stored run was made on, in words, for ``prbench runs`` and the tables' captions:
    :func:`describe_execution` of its identity; a run of given weights trained nothing here (its
    identity is the weights file), so it says so and where it was evaluated."""
    ex = (run.manifest.get("identity") or {}).get("execution")
    if ex:
        return describe_execution(ex)
    env = run.manifest.get("environment") or {}
    where = f"{env.get('device', '?')}, torch {env.get('torch', '?')}"
    if run.given_weights:
        return f"weights given, not trained here; evaluated on {where}"
    return f"{where} (not in its identity: older run)"
