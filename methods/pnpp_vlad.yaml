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
profiles:
  # the set abstractions keep their sampling ratios (1/4, 1/16, 1/64, 1/256 of the points: 3.4 s
  # against 0.52 s a step at 512 points), and batch norm on every per-point layer needs the step
  # size of the PointOE cards (methods/_point_oe.yaml)
  cpu:
    model: {backbone: {npoints: [128, 32, 8, 2]}}
    train: {lr: 1.0e-3}
  smoke:
    model: {backbone: {npoints: [64, 16, 4, 1]}}
    train: {lr: 1.0e-3}
  regress:
    # measured (recall of the training places after 192 steps, working / sign-swapped loss):
    # 36.5 / 31.4 at 1e-3 (the check could not tell them apart), 31.4 / 22.9 at 1e-4, 57.7 / 25.4 at 3e-4.
    # With the authors' Adam (numerics 2) the profile's 192 steps left its loss ratio at 0.89-0.97
    # (3e-4; 0.85-1.07 at 1e-3), at or over the 0.97 bar of a training that did not train; twice
    # the steps, 384, bring it to 0.36-0.50 (results/README.md, "Numbers that hold on every machine")
    model: {backbone: {npoints: [64, 16, 4, 1]}}
    train: {lr: 3.0e-4, epochs: 16}
