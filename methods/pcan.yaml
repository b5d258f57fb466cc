name: pcan
aliases: [pcan_net]
title: PCAN
paper: "Zhang & Xiao, PCAN, CVPR 2019"
source: "XLechter/PCAN:pcan_cls.py, pointnet_util.py, train.py"
summary: PointNetVLAD's PointNet + a PointNet++ attention map weighting NetVLAD's assignment
base: _pointnet.yaml    # the backbone is PointNetVLAD-TF's (§4.3)
model:
  attention:              # vlad_forward in pcan_cls.py (§4.3); the weight multiplies A after the softmax
    name: pcan_attention
    npoint: 256
    radii: [0.1, 0.2, 0.4]
    nsamples: [16, 32, 64]
    mlps: [[16, 16, 32], [32, 32, 64], [32, 64, 64]]
    group_all_mlp: [256, 512]
    fp_mlps: [[256, 128], [128, 128]]
    dropout: 0.5          # tf_util.dropout keep_prob 0.5
    bn_decay: 0.9         # vlad_forward is called without bn_decay: tf_util's default 0.9
loss:
  name: lazy_quadruplet   # PCAN train.py: lazy_quadruplet_loss 0.5 / 0.2 (§5)
  positive: closest       # pcan_cls.py best_pos_distance: reduce_min (§5)
# train: the base recipe is PCAN-TF's (1 query, 2 pos, 8 neg, rotation, 5 of 4000 every 10000; §6)
profiles:
  # the attention map's set abstraction samples 1/16 of the points (256 of 4096): the reduced
  # profiles keep that ratio (at 512 points a fixed 256 would make every other point a centroid,
  # another structure, and cost 5x: 2.3 s against 0.47 s a step)
  cpu:
    model: {attention: {npoint: 32}}
  smoke:
    model: {attention: {npoint: 16}}
  regress:
    model: {attention: {npoint: 16}}
