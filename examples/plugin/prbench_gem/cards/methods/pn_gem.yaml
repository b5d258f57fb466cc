# PN_GeM: PointNetVLAD's PointNet backbone with GeM pooling instead of NetVLAD (an example plugin
# method). It inherits everything else from prbench's own base card, and follows prbench's
# profiles (paper, cpu, smoke).
name: pn_gem
aliases: [pointnet_gem, pn-gem]
title: PN_GeM (example plugin)
summary: PointNet backbone + GeM pooling + FC, batch-hard triplet loss
base: prbench:methods/_base.yaml
model:
  backbone:
    name: pointnet
    widths: [64, 64, 64, 128]
    input_transform: true
    feature_transform: true
    tnet_conv_widths: [64, 128, 1024]
    tnet_fc_widths: [512, 256]
  aggregator: {name: gem}
  head: {name: linear_head}
loss:
  name: batch_hard_triplet
  margin: 0.5
# the smoke-sized profiles shrink the T-Net with the rest, as prbench's own PointNet cards do
# (methods/_pointnet.yaml): at the paper's widths it is most of a smoke step
profiles:
  smoke:
    model:
      backbone: {tnet_conv_widths: [32, 64, 256], tnet_fc_widths: [128, 64]}
  regress:
    model:
      backbone: {tnet_conv_widths: [32, 64, 256], tnet_fc_widths: [128, 64]}
