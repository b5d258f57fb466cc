name: pn_vlad_oe
aliases: [pn_vlad-oe, pn_vald_oe, pnvlad_oe, pointnetvlad_oe]
title: PN_VLAD-OE
paper: "Xia et al., SOE-Net, CVPR 2021 (Table 3: PointNetVLAD with PointOE)"
source: "Yan-Xia/SOE-Net:soe.py (PointOE, no attention), tf_ops/pointSIFT_op"
summary: SOE-Net's PointOE backbone (no T-Net) + loupe NetVLAD
base: _base.yaml
model:
  backbone:               # §4.5: OE radii 0.1/0.1/0.25/0.5 on the original xyz, OE widths
    name: point_oe        # 64/64/128/256, 1x1 convs 64/128/256/local_dim (ReLU, no BN), no T-Net
    radii: [0.1, 0.1, 0.25, 0.5]
    oe_widths: [64, 64, 128, 256]
    conv_widths: [64, 128, 256]
# loss (lazy quadruplet, hardest positive) and train (SOE-Net's recipe): the base, see pn_vlad_s.yaml
