name: pn_vlad_soe
aliases: [pn_vlad-soe, pn_vald_soe, pnvlad_soe, pointnetvlad_soe]
title: PN_VLAD-SOE
paper: "Xia et al., SOE-Net, CVPR 2021 (Table 3 / Table 4: SOE-Net's network with the lazy quadruplet loss)"
source: "Yan-Xia/SOE-Net:soe.py"
summary: PointOE + self-attention + loupe NetVLAD, lazy quadruplet loss
base: _point_oe.yaml
model:
  attention: {name: self_attention, reduction: 4}
# loss (lazy quadruplet, hardest positive) and train (SOE-Net's recipe): the base, see pn_vlad_s.yaml
