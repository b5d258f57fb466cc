# What every method card shares (files starting with "_" are bases, not methods).
#
# Sources (../shared/reference/benchmark-and-methods.md, "§" below): §4 architectures, §5 losses,
# §6 recipes. The recipe here is the one PCAN-TF and SOE-Net-TF share (XLechter/PCAN:train.py,
# Yan-Xia/SOE-Net:train.py), which the PN_VLAD-S/-OE/-SOE ablations and SOE-Net train with;
# pn_vlad.yaml overrides what PointNetVLAD-TF (mikacuy/pointnetvlad:train_pointnetvlad.py) does
# differently.
model:
  num_points: 4096        # points per cloud every recipe feeds (§6)
  local_dim: 1024         # per-point feature width before aggregation (conv5 / conv4 / FP head: §4)
  clusters: 64            # NetVLAD K (loupe cluster_size; the paper's "K = 64")
  output_dim: 256         # descriptor D (loupe output_dim; the dimension table uses 128/256/512)
  gating: true            # context gating after the FC (loupe NetVLAD gating=True, §4.1)
  backbone: null          # set by each method card
  attention: null         # self_attention, pcan_attention, or none
  aggregator: {name: netvlad}      # loupe NetVLAD, add_batch_norm=True (§4.1)
  head: {name: loupe_head}         # FC D·K -> D (N(0, 1/sqrt(K))), BN, context gating (§4.1)
loss:                     # the contract of prbench.losses.build_loss (§5)
  name: lazy_quadruplet   # the paper's Table 3 trains every ablation with it
  margin: 0.5             # α (m1), §5 margins table
  second_margin: 0.2      # β (m2)
  positive: hardest       # SOE-Net's soe.py takes max_p d(q, p) in all its losses (§5)
train:
  queries_per_batch: 1    # PCAN/SOE-Net BATCH_NUM_QUERIES (§6)
  positives: 2
  negatives: 8            # SOE-Net's code default (its help text says 18; §6)
  other_negative: true    # one n* per tuple (§5)
  epochs: 20
  optimizer: tf_adam      # tf.train.AdamOptimizer's arithmetic, as every train script (prbench/train/optim.py; torch_adam: torch.optim.Adam)
  lr: 5.0e-5              # code default (the SOE-Net paper says 5e-4 decayed by 0.7 per 200k steps; §6 follows the code)
  lr_decay: {every: 5, factor: 0.9, floor: 1.0e-5}     # lr = max(lr * factor ** (epoch // every), floor)
  bn_decay: {init: 0.5, rate: 0.5, step: 200000, clip: 0.99, unscheduled: null}   # TF bn_decay schedule (§4.1)
  # unscheduled (engine knob): null keeps the library decays of the batch norms outside the schedule
  # (loupe NetVLAD 0.999, PCAN's map 0.9), as the originals; reduced profiles shorten it for short runs
  rotation: true          # U(-90°, 90°) about z per cloud (get_rotated_tuple, §6)
  mining: {name: latent_knn, start_epoch: 6, refresh_every: 10000, refresh_offset: 29, sampled: 4000, hard: 5}
  # start_epoch is the 0-based epoch index (TF `epoch > 5`); refresh when i % refresh_every == refresh_offset
  # engine knobs (added by the training engine, prbench/train/); these defaults are the official code's:
  accumulate: 1                   # split each step's clouds into this many chunks (gradient accumulation)
  max_queries_per_epoch: 0        # 0: every training query each epoch; profiles cap it
  validation: {every: 0, batches: 5}   # validation loss every N steps (0: at epoch ends only), on 5 batches (i%200==7: 5 batches)
eval:
  batch_size: 11          # clouds per forward pass in PCAN/SOE-Net evaluate.py: 1 + 2 + 8 (§3.1)
