"""The contracts a method's parts keep, checked when its card is resolved
(:func:`prbench.experiment.experiment`), before any data is read or a run folder made, so that a
plugin's mistake is one message naming the part and where it comes from, not a traceback at the
first training step (or, worse, a number):

- **the network**: one forward pass, in eval mode, of the card's model on two random clouds of
  the card's ``num_points``: ``(2, D)`` descriptors with the card's ``output_dim``, finite, of unit
  L2 norm (the evaluator ranks by Euclidean distance between unit vectors). A block that fails is
  named with the shape it was given and the block that gave it.
- **the loss**: the registered object is a factory (called with the card's parameters, it returns
  the loss); the loss takes ``(query (B, D), positives (B, P, D), negatives (B, N, D),
  other_negative (B, D))`` and returns a finite scalar that gradients flow through.

Each is checked once per configuration and process (a few milliseconds at the smoke sizes; at
the paper's, 0.3-1.7 s a network, the forward of two 4,096-point clouds), with torch's random
state left as it was, so that nothing a run computes afterwards depends on it.
"""

from __future__ import annotations

import contextlib
import json
from typing import Any, Callable, Iterator

import torch

from .cards import Card
from .errors import CardError, PrbenchError
from .plugins import NOT_PLUGINS

__all__ = ["ContractError", "PluginCodeError", "origin", "check_network", "check_training", "check_loss",
           "plugin_failure", "naming_plugin_code", "NORM_TOLERANCE"]

#: how far from 1 a descriptor's L2 norm may be (float32 rounding of a normalisation is ~1e-7)
NORM_TOLERANCE = 1e-3

_checked: set[str] = set()


class ContractError(CardError):
    """A method's network or loss that does not keep the contract prbench's engine relies on."""


class PluginCodeError(PrbenchError):
    """An exception raised inside a plugin's code while prbench ran it (a forward, a loss call)."""




@contextlib.contextmanager
def naming_plugin_code(what: Callable[[], str]) -> Iterator[None]:
    """Re-raise an exception from a plugin's code as :func:`plugin_failure` names it (``what()``:
    what prbench was doing); any other as it is."""
    try:
        yield
    except Exception as e:
        named = plugin_failure(e, what())
        if named is None:
            raise
        raise named from e


def plugin_failure(error: BaseException, what: str) -> PluginCodeError | None:
    """``error`` named with the plugin code it was raised in (the innermost frame of a package
    outside prbench, the platform and the standard library: its module, function and line), or
    None where no plugin frame is on its traceback (prbench's own error, shown as it is).
    ``what``: what prbench was doing (``training method card 'x', step 12``). Raise the result
    ``from error``: ``-v`` prints the whole traceback."""
    import sys
    import sysconfig
    import traceback

    if isinstance(error, (PrbenchError, KeyboardInterrupt)):
        return None
    stdlib = sysconfig.get_paths().get("stdlib", "\0")
    frames = traceback.extract_tb(error.__traceback__)
    plugin = None
    for f in frames:
        module = next((m for m in list(sys.modules.values())
                       if getattr(m, "__file__", None) == f.filename), None)
        top = module.__name__.split(".")[0] if module is not None else None
        if top and top not in NOT_PLUGINS and not f.filename.startswith(stdlib):
            plugin = (module.__name__, f)
    if plugin is None:
        return None
    module, f = plugin
    return PluginCodeError(f"{what}: the plugin code in {module} ({f.name}, {f.filename}:{f.lineno}) raised "
                           f"{type(error).__name__}: {error}",
                           hint="run with -v for the whole traceback; `prbench plugin check NAME` runs the "
                                "plugin's contract checks")


def origin(registry, name: str) -> str:
    """Where a registered name comes from, for messages: ``built-in`` or ``plugin <dist> (module
    <module>)``."""
    try:
        entry = registry.entry(name)
    except Exception:  # noqa: BLE001 - an unknown name is reported by its resolver
        return "unknown origin"
    module = getattr(entry.obj, "__module__", None) or type(entry.obj).__module__
    if entry.source == "built-in":
        return "built-in"
    return f"plugin {entry.source} (module {module})"


def _key(card: Card, what: str) -> str:
    return what + json.dumps(card.data.get("model"), sort_keys=True, default=str)


def _where(card: Card) -> str:
    return f"method card {card.name!r} ({card.path})"


def _block_names(card: Card) -> dict[str, str]:
    model = card.data.get("model") or {}
    out = {}
    for role in ("backbone", "attention", "aggregator", "head"):
        section = model.get(role)
        if isinstance(section, dict) and section.get("name"):
            out[role] = str(section["name"])
        elif isinstance(section, str):
            out[role] = section
    return out


def check_network(card: Card) -> None:
    """The card's network keeps the descriptor contract (see the module docstring)."""
    from .catalog import BLOCKS
    from .models import build_model

    key = _key(card, "network")
    if key in _checked:
        return
    model_section = card.data.get("model") or {}
    points = int(model_section.get("num_points", 4096))
    dim = model_section.get("output_dim")
    names = _block_names(card)
    custom = model_section.get("class")
    what = f"model.class {custom!r}" if custom else "the network"
    with torch.random.fork_rng(), torch.no_grad():
        torch.manual_seed(0)
        net = build_model(card).eval()
        seen: list[tuple[str, tuple, tuple | None]] = []     # (role, input shape, output shape)

        def pre(role):
            return lambda m, args: seen.append((role, _shape(args[0] if args else None), None))

        def post(role):
            def hook(m, args, out):
                seen[-1] = (role, seen[-1][1], _shape(out[0] if isinstance(out, tuple) else out))
            return hook

        hooks = []
        for role in ("backbone", "attention", "aggregator", "head"):
            child = getattr(net, role, None)
            if isinstance(child, torch.nn.Module):
                hooks += [child.register_forward_pre_hook(pre(role)), child.register_forward_hook(post(role))]
        x = torch.rand(2, points, 3) * 2 - 1
        try:
            y = net(x)
        except Exception as e:  # noqa: BLE001 - a block's own error, named with its block
            failed = next((s for s in seen if s[2] is None), None)
            if failed is None:
                raise ContractError(f"{_where(card)}: {what} failed on two random clouds {tuple(x.shape)}: "
                                    f"{type(e).__name__}: {e}",
                                    hint="run with -v for the traceback") from e
            role, given, _ = failed
            name = names.get(role, role)
            before = [s for s in seen if s[2] is not None]
            came = (f", the output of the {before[-1][0]} {names.get(before[-1][0], before[-1][0])!r}"
                    if before else "")
            raise ContractError(
                f"{_where(card)}: the {role} block {name!r} ({origin(BLOCKS, name)}) failed on its input "
                f"of shape {given}{came}: {type(e).__name__}: {e}",
                hint=_block_hint(role, model_section) + "; run with -v for the traceback") from e
        finally:
            for h in hooks:
                h.remove()
    problems = []
    if not isinstance(y, torch.Tensor) or y.dim() != 2 or y.shape[0] != 2:
        problems.append(f"it returned {_shape(y)} for 2 clouds, not (2, D)")
    else:
        if dim is not None and y.shape[1] != int(dim):
            problems.append(f"its descriptors have {y.shape[1]} dimensions, the card's model.output_dim is {dim}")
        if not torch.isfinite(y).all():
            problems.append("its descriptors are not finite (NaN or inf)")
        else:
            norms = y.norm(dim=1)
            if ((norms - 1).abs() > NORM_TOLERANCE).any():
                problems.append(f"its descriptors are not L2-normalised (norms {', '.join(f'{float(n):.4g}' for n in norms)})")
    if problems:
        raise ContractError(f"{_where(card)}: {what} ({'plugin code' if custom else origin(BLOCKS, names.get('head', ''))}) "
                            f"breaks the descriptor contract: " + "; ".join(problems),
                            hint="a network maps (B, N, 3) points to (B, D) descriptors of unit L2 norm, D the "
                                 "card's model.output_dim: end forward() with torch.nn.functional.normalize(x, dim=1) "
                                 "(docs/plugins.md, section 'The contracts, checked before any data')")
    _checked.add(key)


def check_training(card: Card) -> None:
    """What training needs of the card's network beyond the descriptor contract (``prbench plugin
    check``): in training mode every trainable parameter gets a finite gradient; in eval mode the
    same clouds give the same descriptors, and a cloud's descriptor does not depend on the others
    in its batch."""
    from .models import build_model

    model_section = card.data.get("model") or {}
    points = int(model_section.get("num_points", 4096))
    with torch.random.fork_rng(), naming_plugin_code(lambda: f"{_where(card)}: training mode"):
        torch.manual_seed(1)
        net = build_model(card).train()
        x = torch.rand(4, points, 3) * 2 - 1
        y = net(x)
        (y @ torch.randn(y.shape[1])).sum().backward()
        none = [n for n, q in net.named_parameters() if q.requires_grad and q.grad is None]
        bad = [n for n, q in net.named_parameters() if q.grad is not None and not torch.isfinite(q.grad).all()]
        net.eval()
        with torch.no_grad():
            a, b, alone = net(x[:3]), net(x[:3]), net(x[:1])
    problems = []
    if none:
        problems.append(f"{len(none)} trainable parameter(s) get no gradient: {', '.join(none[:5])}")
    if bad:
        problems.append(f"non-finite gradients in {', '.join(bad[:5])}")
    if not torch.equal(a, b):
        problems.append("in eval mode the same clouds give other descriptors (randomness left on in eval mode?)")
    elif not torch.allclose(a[:1], alone, atol=1e-5):
        problems.append(f"a cloud's descriptor depends on the other clouds of its batch in eval mode "
                        f"(max difference {float((a[:1] - alone).abs().max()):.2e})")
    if problems:
        raise ContractError(f"{_where(card)}: the network breaks the training contract: " + "; ".join(problems),
                            hint="every parameter a card trains must reach the loss, and evaluation must be a "
                                 "function of each cloud alone (docs/plugins.md, section 'The contracts, "
                                 "checked before any data')")


def _block_hint(role: str, model: dict) -> str:
    local, clusters = model.get("local_dim"), model.get("clusters")
    takes = {
        "backbone": "a backbone takes points (B, N, 3) and returns per-point features (B, N, local_dim)",
        "attention": "an attention block takes (points, features (B, N, local_dim)) and returns (features, weights)",
        "aggregator": f"an aggregator takes per-point features (B, N, local_dim={local}) and returns one vector a "
                      f"cloud (netvlad: (B, clusters={clusters} x local_dim))",
        "head": "a head takes the aggregator's (B, in_dim) and returns (B, output_dim)",
    }
    return takes.get(role, "see docs/plugins.md, section 'The contracts, checked before any data'")


def _shape(t: Any) -> tuple | str:
    if isinstance(t, torch.Tensor):
        return tuple(t.shape)
    if isinstance(t, (tuple, list)):
        return f"a {type(t).__name__} of {len(t)}"
    return type(t).__name__


def check_loss(card: Card, name: str | None, loss: Callable, *, where: str = "") -> None:
    """The built loss ``loss`` (registered as ``name``) keeps the loss contract on random unit
    descriptors of the card's tuple shapes."""
    from .catalog import LOSSES

    key = f"loss {name} {id(type(loss))} " + json.dumps(card.data.get("loss"), sort_keys=True, default=str) + \
        json.dumps([card.get("train.positives", 2), card.get("train.negatives", 8)])
    if key in _checked:
        return
    who = f"{where or _where(card)}: the loss {name!r} ({origin(LOSSES, name) if name else 'a callable'})"
    dim = int(card.get("model.output_dim", 256) or 256)
    p, n = int(card.get("train.positives", 2)), int(card.get("train.negatives", 8))
    with torch.random.fork_rng():
        torch.manual_seed(0)

        def unit(*shape):
            return torch.nn.functional.normalize(torch.randn(*shape), dim=-1).requires_grad_()

        q, pos, neg, other = unit(2, dim), unit(2, p, dim), unit(2, n, dim), unit(2, dim)
        try:
            value = loss(q, pos, neg, other)
        except TypeError as e:
            raise ContractError(f"{who} cannot be called as the engine calls it: {e}",
                                hint="a loss is called loss(query (B, D), positives (B, P, D), negatives (B, N, D), "
                                     "other_negative (B, D)) and returns a scalar (docs/plugins.md, section "
                                     "'The contracts, checked before any data')") from e
        except Exception as e:  # noqa: BLE001 - the loss's own error, named with the loss
            raise ContractError(f"{who} failed on random descriptors of the tuple shapes (B=2, P={p}, N={n}, "
                                f"D={dim}): {type(e).__name__}: {e}", hint="run with -v for the traceback") from e
        problems = []
        if not isinstance(value, torch.Tensor):
            problems.append(f"it returned a {type(value).__name__}, not a tensor")
        elif value.dim() != 0:
            problems.append(f"it returned shape {tuple(value.shape)}, not a scalar (reduce over the batch, e.g. .mean())")
        elif not torch.isfinite(value):
            problems.append(f"it returned {float(value)}")
        elif not value.requires_grad:
            problems.append("no gradient flows through it (it is detached from the descriptors)")
        else:
            value.backward()
            if all(t.grad is None for t in (q, pos, neg, other)):
                problems.append("no gradient reaches the descriptors")
    if problems:
        raise ContractError(f"{who} breaks the loss contract: " + "; ".join(problems),
                            hint="a loss returns one finite scalar per batch that gradients flow through "
                                 "(docs/plugins.md, section 'The contracts, checked before any data')")
    _checked.add(key)
