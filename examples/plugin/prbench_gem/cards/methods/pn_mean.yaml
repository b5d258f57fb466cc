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
loss:
  name: batch_hard_triplet
  margin: 0.5
