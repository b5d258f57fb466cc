"""A plugin module for the regression and launcher tests (loaded with ``--plugin
broken_methods``): a deliberately broken loss, the lazy quadruplet with its sign swapped, so that
training pushes positives away and pulls negatives in; one whose gradients are zero (a training that
does not train); and one that interrupts its own process."""

from prbench.losses import LazyQuadrupletLoss
from prbench.catalog import LOSSES


@LOSSES.register("sign_swapped_lazy_quadruplet")
class SignSwappedLazyQuadruplet(LazyQuadrupletLoss):
    name = "sign_swapped_lazy_quadruplet"

    def per_tuple(self, q, pos, neg, other):
        return -super().per_tuple(q, pos, neg, other)


@LOSSES.register("interrupting_lazy_quadruplet")
class InterruptingLazyQuadruplet(LazyQuadrupletLoss):
    """The lazy quadruplet loss, whose process sends itself SIGTERM at its third call, as a
    ``kill`` or a scheduler would: the launcher tests see what an interrupted job reports."""

    name = "interrupting_lazy_quadruplet"
    calls = 0

    def per_tuple(self, q, pos, neg, other):
        import os
        import signal

        type(self).calls += 1
        if type(self).calls == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return super().per_tuple(q, pos, neg, other)


@LOSSES.register("zero_lazy_quadruplet")
class ZeroLazyQuadruplet(LazyQuadrupletLoss):
    """The lazy quadruplet loss times zero: every gradient is zero, so training takes no step
    (only the batch norms' running statistics follow the data). ``prbench regress`` must see that
    this network did not train, on every numeric platform."""

    name = "zero_lazy_quadruplet"

    def per_tuple(self, q, pos, neg, other):
        return super().per_tuple(q, pos, neg, other) * 0.0
