# PointNetVLAD-TF's PointNet (§4.1), the backbone of pn_vlad, pcan (identical in PCAN-TF, §4.3) and
# pn_vlad_s: input 3x3 and feature 64x64 T-Nets (conv 64-128-1024, FC 512-256, BN + ReLU), main
# convs 64-64-[feature transform]-64-128-local_dim with ReLU and no BN, per-point L2 normalisation
base: _base.yaml
model:
  backbone:
    name: pointnet
    widths: [64, 64, 64, 128]
    input_transform: true
    feature_transform: true
    tnet_conv_widths: [64, 128, 1024]
    tnet_fc_widths: [512, 256]
