name: pn_vlad_oe
aliases: [pn_vlad-oe, pn_vald_oe, pnvlad_oe, pointnetvlad_oe]
title: PN_VLAD-OE
paper: "Xia et al., SOE-Net, CVPR 2021 (Table 3: PointNetVLAD with PointOE)"
source: "Yan-Xia/SOE-Net:soe.py (PointOE, no attention), tf_ops/pointSIFT_op"
summary: SOE-Net's PointOE backbone (no T-Net) + loupe NetVLAD
base: _point_oe.yaml   # PointOE (no T-Net), no attention
# loss (lazy quadruplet, hardest positive) and train (SOE-Net's recipe): the base, see pn_vlad_s.yaml
