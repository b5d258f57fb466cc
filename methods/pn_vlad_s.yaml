name: pn_vlad_s
aliases: [pn_vlad-s, pn_vald_s, pnvlad_s, pointnetvlad_s]
title: PN_VLAD-S
paper: "Xia et al., SOE-Net, CVPR 2021 (Table 3: PointNetVLAD + self-attention)"
source: "mikacuy/pointnetvlad:pointnetvlad_cls.py backbone + Yan-Xia/SOE-Net:soe.py attention_unit"
summary: PointNetVLAD's PointNet + SOE-Net's self-attention unit + loupe NetVLAD
base: _pointnet.yaml    # PointNetVLAD-TF's PointNet (§4.1)
model:
  attention: {name: self_attention, reduction: 4}   # f, g to C/4, h to C (§4.5)
# loss: lazy quadruplet (Table 3 trains every variant with it); which positive the paper does not
# say: the hardest, as SOE-Net's soe.py does in all its losses (the ablations come from that code).
# train: SOE-Net's recipe (the base).
