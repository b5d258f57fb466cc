name: pnpp_vlad
aliases: [pn++vlad, pn++_vlad, pointnet++vlad, pnppvlad]
title: PN++VLAD
paper: "Xia et al., SOE-Net, CVPR 2021 (Table 3 ablation: PointNet replaced by PointNet++)"
source: "no public code; PointNet++ per-point configuration of charlesq34/pointnet2 (pointnet2_sem_seg), see prbench/nn/pointnet2.py"
summary: PointNet++ encoder-decoder with per-point local_dim features + loupe NetVLAD
base: _base.yaml
model:
  # Design (no PN++VLAD code exists, §4.4): PointNet++'s per-point (semantic segmentation) layout,
  # 4 SA levels and 4 FP levels back to every point, then a 1x1 conv to local_dim with ReLU and no
  # BN and the per-point L2 norm, as PointNetVLAD's conv5, feeding the same NetVLAD. Radii in the
  # benchmark's unit-normalised space (PCAN uses 0.1/0.2/0.4 there).
  backbone:
    name: pointnet2
    npoints: [1024, 256, 64, 16]
    radii: [0.1, 0.2, 0.4, 0.8]
    nsamples: [32, 32, 32, 32]
    sa_mlps: [[32, 32, 64], [64, 64, 128], [128, 128, 256], [256, 256, 512]]
    fp_mlps: [[256, 256], [256, 256], [256, 128], [128, 128, 128]]
# loss and train: the base (lazy quadruplet as Table 3; hardest positive and SOE-Net's recipe,
# because the SOE-Net authors trained this ablation with their code; the paper does not say more)
