# SOE-Net paper, Table 5 (label tab: dimension analysis): output dimension D of the global descriptor.
name: dimension
aliases: [dimensions, table5, table-5]
title: "Table 5: average recall (%) at top 1% for global descriptor dimensions D = 128, 256, 512"
source: "Xia et al., SOE-Net, CVPR 2021, Table 5"
protocol: baseline
datasets: [oxford, university, residential, business]
metrics: [recall_at_1pct]
rows: [dataset]
columns: [variant]
variants:
  - {label: "D=128", group: SOE-Net, method: soe, set: [model.output_dim=128]}
  - {label: "D=256", group: SOE-Net, method: soe, set: [model.output_dim=256]}
  - {label: "D=512", group: SOE-Net, method: soe, set: [model.output_dim=512]}
  - {label: "D=128", group: DAGC, reported_only: true}
  - {label: "D=256", group: DAGC, reported_only: true}
  - {label: "D=512", group: DAGC, reported_only: true}
reported:
  "SOE-Net D=128": {oxford: 95.30, university: 91.24, residential: 90.53, business: 85.88}
  "SOE-Net D=256": {oxford: 96.40, university: 93.17, residential: 91.47, business: 88.45}
  "SOE-Net D=512": {oxford: 96.70, university: 94.47, residential: 91.00, business: 89.29}
  "DAGC D=128": {oxford: 84.43, university: 81.17, residential: 72.39, business: 69.57}
  "DAGC D=256": {oxford: 87.49, university: 83.49, residential: 75.68, business: 71.21}
  "DAGC D=512": {oxford: 85.72, university: 83.02, residential: 74.46, business: 68.74}
