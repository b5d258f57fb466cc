"""The five metric-learning losses of the PointNetVLAD benchmark, one signature.

Every loss maps ``(query, positives, negatives, other_negative)`` of shapes ``(B, D)``,
``(B, P, D)``, ``(B, N, D)``, ``(B, D)`` to a scalar: a per-tuple value, then the mean over the
B tuples. Distances are **squared** Euclidean, ``d(a, b) = sum((a - b) ** 2)`` (the TF code's
``reduce_sum(squared_difference)``). ``[x]+ = max(x, 0)``.

Which positive enters the hinge (reference §5):

* ``positive="hardest"`` (default): ``d_p = max_i d(q, p_i)``, the paper's Eqs. 6-10 and SOE-Net's
  ``soe.py`` for all of its losses, and the PyTorch port's default;
* ``positive="closest"``: ``d_p = min_i d(q, p_i)``, PointNetVLAD's and PCAN's TF code.

Built-ins register in :data:`prbench.catalog.LOSSES`; :func:`build_loss` also accepts any
callable with the same signature, unregistered. Which tuples a loss sees (hard-negative mining) is
:mod:`prbench.mining`'s business, not the loss's.
"""

from __future__ import annotations

from typing import Any, Callable

import torch

from .errors import PrbenchError
from .catalog import LOSSES
from .specs import resolve_call

__all__ = [
    "build_loss", "squared_distances", "best_positive_distance",
    "TripletLoss", "LazyTripletLoss", "QuadrupletLoss", "LazyQuadrupletLoss", "HPHNQuadrupletLoss",
    "POSITIVE_CHOICES",
]

POSITIVE_CHOICES = ("hardest", "closest")

LossFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def squared_distances(anchor: torch.Tensor, others: torch.Tensor) -> torch.Tensor:
    """``d(anchor_b, others_bj)`` for ``anchor`` (B, D) and ``others`` (B, K, D): shape (B, K)."""
    return ((others - anchor.unsqueeze(1)) ** 2).sum(dim=-1)


def best_positive_distance(query: torch.Tensor, positives: torch.Tensor, positive: str) -> torch.Tensor:
    """The positive distance of each tuple, (B,): the hardest (max) or the closest (min)."""
    d = squared_distances(query, positives)
    return d.max(dim=1).values if positive == "hardest" else d.min(dim=1).values


def _check_shapes(q: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor, other: torch.Tensor) -> None:
    if q.dim() != 2 or pos.dim() != 3 or neg.dim() != 3 or other.dim() != 2:
        raise ValueError("losses take query (B, D), positives (B, P, D), negatives (B, N, D), "
                         f"other_negative (B, D); got {tuple(q.shape)}, {tuple(pos.shape)}, "
                         f"{tuple(neg.shape)}, {tuple(other.shape)}")
    b, d = q.shape
    if pos.shape[0] != b or neg.shape[0] != b or other.shape[0] != b:
        raise ValueError(f"batch sizes differ: {b}, {pos.shape[0]}, {neg.shape[0]}, {other.shape[0]}")
    if pos.shape[2] != d or neg.shape[2] != d or other.shape[1] != d:
        raise ValueError(f"descriptor sizes differ: {d}, {pos.shape[2]}, {neg.shape[2]}, {other.shape[1]}")
    if pos.shape[1] == 0 or neg.shape[1] == 0:
        raise ValueError("a tuple needs at least one positive and one negative")


def _number(loss: str, key: str, value: Any) -> float:
    """A margin: a number, at least 0 (a negative margin asks for negatives nearer than positives)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PrbenchError(f"loss {loss!r}: {key} must be a number, got {value!r}",
                           hint=f"for example --set loss.{key}=0.5")
    if not float(value) >= 0:
        raise PrbenchError(f"loss {loss!r}: {key} must be at least 0, got {value!r}",
                           hint=f"for example --set loss.{key}=0.5")
    return float(value)


def _positive(loss: str, value: Any) -> str:
    if value not in POSITIVE_CHOICES:
        raise PrbenchError(f"loss {loss!r}: positive must be one of {', '.join(POSITIVE_CHOICES)}, "
                           f"got {value!r}", hint="--set loss.positive=hardest")
    return value


class _TupleLoss:
    """Shared plumbing: parameters, shape checks, the batch mean."""

    name = "?"

    def __init__(self, margin: float = 0.5, positive: str = "hardest"):
        self.margin = _number(self.name, "margin", margin)
        self.positive = _positive(self.name, positive)

    def per_tuple(self, q, pos, neg, other) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, query: torch.Tensor, positives: torch.Tensor, negatives: torch.Tensor,
                 other_negative: torch.Tensor) -> torch.Tensor:
        _check_shapes(query, positives, negatives, other_negative)
        return self.per_tuple(query, positives, negatives, other_negative).mean()

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"{type(self).__name__}({params})"


class _QuadrupletBase(_TupleLoss):
    def __init__(self, margin: float = 0.5, second_margin: float = 0.2, positive: str = "hardest"):
        super().__init__(margin, positive)
        self.second_margin = _number(self.name, "second_margin", second_margin)


@LOSSES.register("triplet")
class TripletLoss(_TupleLoss):
    """Triplet: mean_b sum_j [α + d_p − d(q, n_j)]+ (Eq. 5, first term, over all negatives)."""

    name = "triplet"

    def per_tuple(self, q, pos, neg, other):
        d_p = best_positive_distance(q, pos, self.positive)
        return torch.relu(self.margin + d_p.unsqueeze(1) - squared_distances(q, neg)).sum(dim=1)


@LOSSES.register("lazy_triplet")
class LazyTripletLoss(_TupleLoss):
    """Lazy triplet: mean_b max_j [α + d_p − d(q, n_j)]+ (Eq. 6, first term)."""

    name = "lazy_triplet"

    def per_tuple(self, q, pos, neg, other):
        d_p = best_positive_distance(q, pos, self.positive)
        return torch.relu(self.margin + d_p.unsqueeze(1) - squared_distances(q, neg)).max(dim=1).values


@LOSSES.register("quadruplet")
class QuadrupletLoss(_QuadrupletBase):
    """Quadruplet: triplet(α) + mean_b sum_j [β + d_p − d(n*, n_j)]+ (Eq. 5).

    The second term compares the other negative n* with the negatives, not with the query.
    """

    name = "quadruplet"

    def per_tuple(self, q, pos, neg, other):
        d_p = best_positive_distance(q, pos, self.positive).unsqueeze(1)
        first = torch.relu(self.margin + d_p - squared_distances(q, neg)).sum(dim=1)
        second = torch.relu(self.second_margin + d_p - squared_distances(other, neg)).sum(dim=1)
        return first + second


@LOSSES.register("lazy_quadruplet")
class LazyQuadrupletLoss(_QuadrupletBase):
    """Lazy quadruplet: max_j [α + d_p − d(q, n_j)]+ + max_j [β + d_p − d(n*, n_j)]+ (Eq. 6).

    PointNetVLAD's and PCAN's training loss (α 0.5, β 0.2, with ``positive="closest"`` in their code).
    """

    name = "lazy_quadruplet"

    def per_tuple(self, q, pos, neg, other):
        d_p = best_positive_distance(q, pos, self.positive).unsqueeze(1)
        first = torch.relu(self.margin + d_p - squared_distances(q, neg)).max(dim=1).values
        second = torch.relu(self.second_margin + d_p - squared_distances(other, neg)).max(dim=1).values
        return first + second


@LOSSES.register("hphn_quadruplet", aliases=["hphn"])
class HPHNQuadrupletLoss(_TupleLoss):
    """HPHN quadruplet: [γ + max_i d(q, p_i) − min(min_j d(q, n_j), min_j d(n*, n_j))]+ (Eqs. 7-11).

    SOE-Net's loss: one hinge with one margin γ (default 0.5) on the hardest positive (Eq. 7) and
    the harder of the two hardest-negative distances (Eqs. 8-10). ``positive="closest"`` swaps the
    hardest positive for the closest one (not in the paper; offered for ablations).
    """

    name = "hphn_quadruplet"

    def per_tuple(self, q, pos, neg, other):
        d_p = best_positive_distance(q, pos, self.positive)
        d_hn = torch.minimum(squared_distances(q, neg).min(dim=1).values,
                             squared_distances(other, neg).min(dim=1).values)
        return torch.relu(self.margin + d_p - d_hn)


def build_loss(name_or_callable: str | LossFn, **params: Any) -> LossFn:
    """A loss ``loss(query, positives, negatives, other_negative) -> scalar``.

    ``name_or_callable`` is a registered name (``triplet``, ``lazy_triplet``, ``quadruplet``,
    ``lazy_quadruplet``, ``hphn_quadruplet`` or an alias) built with ``params`` (``margin``,
    ``second_margin``, ``positive``; ``None`` values are dropped), or any callable with the loss
    signature, returned as it is (it takes no ``params``). A parameter the loss does not take is an
    error naming the ones it does.
    """
    params = {k: v for k, v in params.items() if v is not None}
    if not isinstance(name_or_callable, str):
        if not callable(name_or_callable):
            raise PrbenchError(f"a loss must be a registered name or a callable, got {name_or_callable!r}")
        if params:
            raise PrbenchError(f"loss parameters {sorted(params)} given with a callable loss "
                               f"{name_or_callable!r}; configure the callable itself instead")
        return name_or_callable
    spec = resolve_call(LOSSES, "loss", {"name": name_or_callable, **params}, explicit=params,
                        where="build_loss", key="loss", origin="build_loss(..., {param}=...)")
    return LOSSES.build(spec.name, **spec.kwargs)
