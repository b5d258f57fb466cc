# PN_Mean: a method whose card points at a model class of the plugin's own (model.class) instead of
# composing prbench blocks: PointNet features, mean pooling, a linear projection.
name: pn_mean
aliases: [pointnet_mean]
title: PN_Mean (example plugin, model.class)
summary: PointNet backbone + mean pooling + FC, a model class of the plugin's own
base: prbench:methods/_base.yaml
model:
  class: prbench_gem.model:PointNetMeanNet
  widths: [64, 64, 64, 128]
  input_transform: true
  tnet_conv_widths: [64, 128, 1024]   # the input T-Net, PointNetVLAD's widths
  tnet_fc_widths: [512, 256]
loss:
  name: batch_hard_triplet
  margin: 0.5
# the smoke-sized profiles shrink the T-Net with the rest, as prbench's own PointNet cards do
# (methods/_pointnet.yaml): at the paper's widths it is most of a smoke step
profiles:
  smoke:
    model:
      tnet_conv_widths: [32, 64, 256]
      tnet_fc_widths: [128, 64]
  regress:
    model:
      tnet_conv_widths: [32, 64, 256]
      tnet_fc_widths: [128, 64]
