"""Whether a training run trained: a fixed measuring loss on fixed training tuples, before and after.

The recall of the training places (``prbench regress``'s fit) cannot tell a working training from
none for the PointNet-based methods at a CI budget: their untrained network, with the data's
batch-norm statistics, already retrieves about 89 % of the places it would train on (pcan 88.8,
pn_vlad_s 93, measured on the smoke tree; results/README.md, "Numbers that hold on every
machine"). The training objective moves for every method: this module measures it with one loss
fixed for every card (the lazy quadruplet, α 0.5, β 0.2: PointNetVLAD's, independent of the loss a
run trains with, so that a broken or zero training loss cannot measure itself), on ``n`` tuples
drawn once from the training set with a fixed seed (random negatives), in training mode (batch
statistics, as a training step sees them; running statistics untouched), with dropout drawn from
a fixed seed. A network whose weights did not move gives a ratio of exactly 1.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

#: tuples in the measurement, and the seed that draws them and every dropout mask
TUPLES = 64
SEED = 123


def fixed_tuple_loss(model: torch.nn.Module, ts, root, *, num_points: int, positives: int, negatives: int,
                     queries_per_batch: int = 1, n: int = TUPLES, device: str | torch.device = "cpu") -> float:
    """The lazy quadruplet loss (α 0.5, β 0.2) of ``model`` on ``n`` fixed tuples of ``ts``, batch by
    batch as training composes them (``queries_per_batch`` tuples a batch), in training mode."""
    from ..data.tuples import CloudStore, sample_tuple
    from ..losses import LazyQuadrupletLoss
    from .step import split_descriptors

    rng = np.random.default_rng(SEED)
    tuples = []
    for i in rng.permutation(len(ts)):
        t = sample_tuple(ts, int(i), positives, negatives, rng)
        if not isinstance(t, str):
            tuples.append(t)
        if len(tuples) == n:
            break
    if len(tuples) < queries_per_batch:
        raise ValueError(f"the training set has {len(tuples)} complete tuples, fewer than one batch")
    store = CloudStore(root, ts.files, num_points, preload=False)
    loss = LazyQuadrupletLoss(margin=0.5, second_margin=0.2)
    dev = torch.device(device)
    net = copy.deepcopy(model).to(dev).train()
    values = []
    with torch.no_grad(), torch.random.fork_rng(devices=[dev] if dev.type == "cuda" else []):
        torch.manual_seed(SEED)
        for b in range(0, len(tuples) - queries_per_batch + 1, queries_per_batch):
            batch = tuples[b:b + queries_per_batch]
            clouds = store.get(np.concatenate([t.indices() for t in batch])).to(dev)
            values.append(float(loss(*split_descriptors(net(clouds), queries_per_batch, positives, negatives))))
    return float(np.mean(values))
