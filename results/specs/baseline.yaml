# SOE-Net paper, Table 1 (shared/papers/soe-net-cvpr2021.tex, label table:baseline).
name: baseline
aliases: [table1, table-1]
title: "Table 1: average recall (%) at top 1% for each network, baseline protocol"
source: "Xia et al., SOE-Net, CVPR 2021, Table 1"
protocol: baseline          # trained on Oxford only
datasets: [oxford, university, residential, business]
metrics: [recall_at_1pct]
rows: [dataset]
columns: [variant]
variants:
  - {label: SOE, method: soe}
  - {label: DAGC, reported_only: true}    # no public PyTorch implementation; paper value only
  - {label: DH3D, reported_only: true}    # own 8192-point Oxford preparation (field notes §1a)
  - {label: LPD, reported_only: true}     # relies on ten hand-crafted features; not in prbench
  - {label: PCAN, method: pcan}
  - {label: PN_VLAD, method: pn_vlad}
# SOE-Net against each measured baseline, and the two baselines (first minus second)
comparisons: [[SOE, PCAN], [SOE, PN_VLAD], [PCAN, PN_VLAD]]
reported:   # the paper's Table 1, AR@1% (a missing entry is '-' in the paper)
  SOE: {oxford: 96.40, university: 93.17, residential: 91.47, business: 88.45}
  DAGC: {oxford: 87.49, university: 83.49, residential: 75.68, business: 71.21}
  DH3D: {oxford: 84.26}
  LPD: {oxford: 94.92, university: 96.00, residential: 90.46, business: 89.14}
  PCAN: {oxford: 83.81, university: 79.05, residential: 71.18, business: 66.82}
  PN_VLAD: {oxford: 80.31, university: 72.63, residential: 69.75, business: 65.30}
