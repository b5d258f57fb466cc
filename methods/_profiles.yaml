# Profiles of the method cards (owned by the training engine; see prbench/cards.py). A profile
# scales a run to the hardware through the common model: keys and the train: schedule, never the
# structure. `paper` is the cards as written.
#
# What a profile may change: points per cloud (fewer than 4096: farthest point sampling of each
# submap, prbench/data/subsample.py), layer widths, NetVLAD clusters, descriptor size, the number
# of centroids a set abstraction samples (cards keep its ratio to the points); epochs, training
# queries per epoch, negatives per tuple, the learning rate, the rotation augmentation, the mining
# cadence and the validation batches. It never removes or swaps a block, a loss or the schedule's
# form. A card adds what differs for its backbone under `profiles:` (methods/_point_oe.yaml).
#
# Besides the overrides, each profile says (keys that describe it; they never enter a card):
#   summary         one line for `prbench list profiles`
#   synthetic_size  the synthetic tree (smoke, cpu or full) that --synthetic uses when no tree is named
#   cpu_threads     torch's CPU threads without --threads or PRBENCH_THREADS (absent: torch's choice,
#                   one per core); the small ops of the reduced profiles run fastest on one
#                   (results/performance.md, "Threads"), and the count is part of a CPU run's identity
paper:
  summary: the method cards as published (4096 points, 1024-d local features, K = 64, D = 256, 20 epochs)
  synthetic_size: full

cpu:
  summary: about 16 (PN_VLAD) to 75 (SOE-Net) minutes per method on one CPU core with the synthetic tree at --size cpu (512 points, eight epochs of 512 queries)
  synthetic_size: cpu
  cpu_threads: 1
  # Measured on synth-oxford (cpu size, seed 0; results/README.md): at this budget the rotation
  # augmentation of the SOE-Net/PCAN recipe (U(-90, 90) deg per cloud) keeps every network that
  # uses it below its untrained start (PN_VLAD-S 26.7 with it against 31.5 untrained, 40.0
  # without), and 256 points hold too little local structure for PointNet++ and PointOE (a
  # training-free bag of local shapes: 8.7 AR@1 at 256, 19.0 at 512, 36.9 at all 4,096 points;
  # generator 1's tree).
  # The cards set what differs by backbone (methods/_point_oe.yaml, pnpp_vlad.yaml, pcan.yaml).
  # Eight epochs, one budget for every method so that the ablation compares like with like: at two
  # (1,024 tuples) PN_VLAD, PCAN, PN++VLAD and the PointOE methods stay within a few points of
  # their untrained networks; at six PN_VLAD gains 8.9 AR@1 and PCAN 5.7 on generator 2's tree, at
  # eight 12.9 and 15.6 (results/README.md, "Training that shows"). Eight-epoch runs continue the
  # stored six-epoch ones (docs/training.md, "Longer budgets continue shorter runs").
  model: {num_points: 512, local_dim: 64, clusters: 8, output_dim: 32}
  train:
    epochs: 8
    max_queries_per_epoch: 512
    negatives: 8
    lr: 1.0e-4            # PointNet-based cards; batch-normalised per-point backbones 1e-3 (their cards)
    rotation: false
    bn_decay: {unscheduled: 0.9}   # loupe NetVLAD's 0.999 would leave the running averages at their start
    mining: {start_epoch: 1, refresh_every: 256, refresh_offset: 29, sampled: 400, hard: 4}
    validation: {every: 0, batches: 5}
  eval: {batch_size: 64}

smoke:
  summary: seconds per method on the smoke tree, for tests (not a result)
  synthetic_size: smoke
  cpu_threads: 1
  model: {num_points: 256, local_dim: 32, clusters: 4, output_dim: 16}
  train:
    epochs: 3
    max_queries_per_epoch: 24
    negatives: 4
    lr: 1.0e-4
    rotation: false
    bn_decay: {unscheduled: 0.9}
    mining: {start_epoch: 1, refresh_every: 8, refresh_offset: 3, sampled: 64, hard: 2}
    validation: {every: 0, batches: 2}
  eval: {batch_size: 64}

regress:
  summary: the recall regression check (prbench regress, CI) on the smoke tree; long enough that every method's training lowers its fixed loss (the loss ratio)
  synthetic_size: smoke
  cpu_threads: 1
  # the smoke sizes, 8 epochs of 24 queries (192 steps; PN++VLAD 16 epochs, its card): every
  # working training lowers the fixed loss of prbench regress to 0.17-0.77 of the untrained
  # network's, a constant loss leaves it at exactly 1 and a sign-swapped one raises it, on four
  # numeric platforms and three seeds (numerics 2; results/README.md; tests/test_regress.py).
  # Recall alone cannot tell them apart here.
  # The PointNet cards' smaller T-Nets at this profile are in methods/_pointnet.yaml
  model: {num_points: 256, local_dim: 32, clusters: 4, output_dim: 16}
  train:
    epochs: 8
    max_queries_per_epoch: 24
    negatives: 4
    lr: 1.0e-4
    rotation: false
    bn_decay: {unscheduled: 0.9}
    mining: {start_epoch: 1, refresh_every: 8, refresh_offset: 3, sampled: 64, hard: 2}
    validation: {every: 0, batches: 2}
  eval: {batch_size: 64}
