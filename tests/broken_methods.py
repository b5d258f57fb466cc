"""A plugin module for the regression and launcher tests (loaded with ``--plugin
broken_methods``): a deliberately broken loss, the lazy quadruplet with its sign swapped, so that
training pushes positives away and pulls negatives in; one that is a constant to the network (a
training that does not train); and one that interrupts its own process."""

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


@LOSSES.register("constant_lazy_quadruplet")
class ConstantLazyQuadruplet(LazyQuadrupletLoss):
    """The lazy quadruplet loss times zero: a constant to the optimiser, whose gradient reaches
    every weight and is zero there, so training takes no step (only the batch norms' running
    statistics follow the data), and which keeps every contract prbench checks before training
    (a finite scalar that gradients flow through: a detached loss is refused there,
    ``tests/test_plugin_contracts.py``). ``prbench regress`` must see that this network did not
    train, on every numeric platform."""

    name = "constant_lazy_quadruplet"

    def per_tuple(self, q, pos, neg, other):
        return super().per_tuple(q, pos, neg, other) * 0.0
