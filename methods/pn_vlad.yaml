name: pn_vlad
aliases: [pointnetvlad, pointnet_vlad, pnvlad]
title: PointNetVLAD
paper: "Uy & Lee, PointNetVLAD, CVPR 2018"
source: "mikacuy/pointnetvlad:pointnetvlad_cls.py, transform_nets.py, loupe.py, train_pointnetvlad.py"
summary: PointNet (T-Nets with BN, convs without BN) + loupe NetVLAD, lazy quadruplet loss
base: _pointnet.yaml    # PointNetVLAD-TF's PointNet backbone (§4.1)
model:
  # tf_util.py batch_norm_template: tf.nn.moments (the biased variance) into an ExponentialMovingAverage
  backbone: {tnet_moving_variance: biased}
loss:
  name: lazy_quadruplet   # train_pointnetvlad.py: lazy_quadruplet_loss, m1 0.5, m2 0.2 (§5)
  positive: closest       # best_pos = min_p d(q, p) in pointnetvlad_cls.py (§5)
train:                    # train_pointnetvlad.py defaults (§6)
  queries_per_batch: 2
  positives: 2
  negatives: 18           # 2 · (1 + 2 + 18 + 1) = 44 clouds per step
  rotation: false         # get_rotated_tuple / jitter are commented out
  mining: {refresh_every: 700, hard: 10}   # epoch > 5 and i % 700 == 29; 10 of 4000
eval:
  batch_size: 51          # evaluate.py: 3 queries · (1 + 4 + 12) clouds per forward pass (§3.1)
