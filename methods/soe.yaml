name: soe
aliases: [soe-net, soenet]
title: SOE-Net
paper: "Xia et al., SOE-Net, CVPR 2021"
source: "Yan-Xia/SOE-Net:soe.py, train.py, tf_ops/pointSIFT_op"
summary: PointOE + self-attention + loupe NetVLAD, HPHN quadruplet loss
base: _point_oe.yaml
model:
  attention: {name: self_attention, reduction: 4}   # attention_unit in vlad_forward (§4.5)
loss:
  name: hphn_quadruplet   # SOE-Net train.py: HPHN_quadruplet_loss (§5), one hinge
  margin: 0.5             # γ = --margin 0.5 (the paper's margin table: best at 0.5)
  second_margin: 0.2      # not used by HPHN; kept so --set loss.name=lazy_quadruplet has its β
  positive: hardest       # soe.py best_pos = max_p d(q, p)
# train: SOE-Net-TF's recipe (the base): 1/2/8, rotation, lr 5e-5, 5 of 4000 every 10000 (§6)
