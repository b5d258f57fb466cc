# What the three PointOE cards share (soe, pn_vlad_oe, pn_vlad_soe): SOE-Net's PointOE backbone
# (§4.5: OE radii 0.1/0.1/0.25/0.5 on the original xyz, OE widths 64/64/128/256, 1x1 convs
# 64/128/256/local_dim with ReLU and no BN, no T-Net) and what the reduced profiles change for it.
base: _base.yaml
model:
  backbone:
    name: point_oe
    radii: [0.1, 0.1, 0.25, 0.5]
    oe_widths: [64, 64, 128, 256]
    conv_widths: [64, 128, 256]
profiles:
  # Batch norm after every per-point layer (12 in the OE units) makes the untrained network's
  # training-mode features uninformative (results/README.md): at a reduced budget its weights must
  # move far from their start, which lr 1e-4 cannot do in 1,024 steps (weights move 2-7 %) and
  # 1e-3 does (synth-oxford AR@1 at 512 points: 8.6 at 1e-4, 16.4 at 5e-4, 18.8-19.3 at 1e-3,
  # 10.6 at 2e-3). PointNet-based cards keep 1e-4: 1e-3 wrecks their informative start.
  cpu:
    train: {lr: 1.0e-3}
  smoke:
    model:
      backbone: {oe_widths: [16, 16, 32, 32], conv_widths: [16, 32, 32]}
    train: {lr: 1.0e-3}
  regress:
    model:
      backbone: {oe_widths: [16, 16, 32, 32], conv_widths: [16, 32, 32]}
    train: {lr: 1.0e-3}
