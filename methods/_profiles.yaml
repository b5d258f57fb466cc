# Profiles of the method cards (owned by the training engine; see prbench/cards.py). A profile
# scales a run to the hardware through the common model: keys and the train: schedule, never the
# structure. `paper` is the cards as written.
#
# What a profile may change: points per cloud, local feature width, NetVLAD clusters, descriptor
# size; epochs, training queries per epoch, negatives per tuple, the mining cadence and the
# validation batches. It never removes or swaps a block, a loss or the schedule's form.
paper:
  summary: the method cards as published (4096 points, 1024-d local features, K = 64, D = 256, 20 epochs)

cpu:
  summary: minutes per method on one CPU core with the synthetic tree at --size cpu (1,024 training submaps, 1,024 tuples per run)
  model: {num_points: 256, local_dim: 64, clusters: 8, output_dim: 32}
  train:
    # 2 epochs of 512 training queries: the six tables (16 runs, PCAN and PN++VLAD ~1 s a step)
    # fit in about 1.5 hours of one core; measured AR@1% of pn_vlad on synth-oxford: 27.5
    # untrained, 42.6 after 3 epochs of all 1,024 queries
    epochs: 2
    max_queries_per_epoch: 512
    negatives: 8
    lr: 1.0e-4            # measured: 5e-4 overfits these short runs (recall below the untrained network)
    bn_decay: {unscheduled: 0.9}   # loupe NetVLAD's 0.999 would leave the running averages at their start
    mining: {start_epoch: 1, refresh_every: 256, refresh_offset: 29, sampled: 400, hard: 4}
    validation: {every: 0, batches: 5}
  eval: {batch_size: 64}

smoke:
  summary: seconds per method on the smoke tree, for tests and CI (not a result)
  model: {num_points: 256, local_dim: 32, clusters: 4, output_dim: 16}
  train:
    epochs: 3
    max_queries_per_epoch: 24
    negatives: 4
    lr: 1.0e-4
    bn_decay: {unscheduled: 0.9}
    mining: {start_epoch: 1, refresh_every: 8, refresh_offset: 3, sampled: 64, hard: 2}
    validation: {every: 0, batches: 2}
  eval: {batch_size: 64}
