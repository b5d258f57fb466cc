"""A plugin module for the regression tests (loaded with ``--plugin broken_methods``): a
deliberately broken loss, the lazy quadruplet with its sign swapped, so that training pushes
positives away and pulls negatives in."""

from prbench.losses import LazyQuadrupletLoss
from prbench.catalog import LOSSES


@LOSSES.register("sign_swapped_lazy_quadruplet")
class SignSwappedLazyQuadruplet(LazyQuadrupletLoss):
    name = "sign_swapped_lazy_quadruplet"

    def per_tuple(self, q, pos, neg, other):
        return -super().per_tuple(q, pos, neg, other)
