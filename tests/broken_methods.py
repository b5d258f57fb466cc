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
    """The lazy quadruplet loss of descriptors detached from the network (a ``.detach()`` too
    many): a constant to the optimiser, so no gradient reaches a weight and training takes no
    step (only the batch norms' running statistics follow the data). ``prbench regress`` must see
    that this network did not train, on every numeric platform. The backward pass ends at the loss,
    so this training costs the forward passes only."""

    name = "constant_lazy_quadruplet"

    def per_tuple(self, q, pos, neg, other):
        return super().per_tuple(q.detach(), pos.detach(), neg.detach(), other.detach()).requires_grad_()
