name: pn_vlad
aliases: [pointnetvlad, pointnet_vlad, pnvlad]
title: PointNetVLAD
paper: "Uy & Lee, PointNetVLAD, CVPR 2018"
source: "mikacuy/pointnetvlad:pointnetvlad_cls.py, transform_nets.py, loupe.py, train_pointnetvlad.py"
summary: PointNet (T-Nets with BN, convs without BN) + loupe NetVLAD, lazy quadruplet loss
base: _base.yaml
model:
  # §4.1: input 3x3 and feature 64x64 T-Nets (conv 64-128-1024, FC 512-256, BN + ReLU), main convs
  # 64-64-[feature transform]-64-128-local_dim with ReLU and no BN, per-point L2 normalisation
  backbone:
    name: pointnet
    widths: [64, 64, 64, 128]
    input_transform: true
    feature_transform: true
    tnet_conv_widths: [64, 128, 1024]
    tnet_fc_widths: [512, 256]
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
