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
    # the T-Net batch norms' running variance: tf.contrib.layers.batch_norm's fused kernel, n/(n-1),
    # in PCAN's and SOE-Net's tf_util (pn_vlad.yaml: PointNetVLAD's own tf_util, biased)
    tnet_moving_variance: unbiased
profiles:
  # the smoke-sized profiles shrink the T-Nets with the rest. At the paper's widths they were 85 %
  # of a smoke step's multiply-adds (conv 64-128-1024 per point against the main convs' 25 k) and
  # made 62 MB PN_VLAD and 72 MB PCAN smoke checkpoints (the feature transform's 256 -> 4096 layer
  # and its Adam moments). Measured at the regress profile (loss ratio of the working loss, seed
  # 0, native): conv 16-32-64 / FC 32-16 trains too little for the check (PCAN 0.85, PN_VLAD
  # 0.54, against 0.49 and 0.18 at the paper's widths); 32-64-256 / 128-64 keeps it (0.56, 0.57)
  # at a third of the step. cpu keeps the paper's widths: its committed runs were made with them
  smoke:
    model:
      backbone: {tnet_conv_widths: [32, 64, 256], tnet_fc_widths: [128, 64]}
  regress:
    model:
      backbone: {tnet_conv_widths: [32, 64, 256], tnet_fc_widths: [128, 64]}
