# SOE-Net paper, Table 2 (label table:refinement).
name: refinement
aliases: [refine, table2, table-2]
title: "Table 2: average recall (%) at top 1% and top 1, refinement protocol (trained on Oxford, U.S. and R.A.)"
source: "Xia et al., SOE-Net, CVPR 2021, Table 2"
protocol: refine
datasets: [oxford, university, residential, business]
metrics: [recall_at_1pct, recall_at_1]
rows: [dataset]
columns: [metric, variant]
variants:
  - {label: SOE, method: soe}
  - {label: DAGC, reported_only: true}
  - {label: PCAN, method: pcan}
reported:
  SOE:
    recall_at_1pct: {oxford: 96.43, university: 97.67, residential: 95.90, business: 92.59}
    recall_at_1: {oxford: 89.28, university: 91.75, residential: 90.19, business: 88.96}
  DAGC:
    recall_at_1pct: {oxford: 87.78, university: 94.29, residential: 93.36, business: 88.51}
    recall_at_1: {oxford: 71.39, university: 86.34, residential: 82.78, business: 81.29}
  PCAN:
    recall_at_1pct: {oxford: 86.40, university: 94.07, residential: 92.27, business: 87.00}
    recall_at_1: {oxford: 70.72, university: 83.69, residential: 82.26, business: 80.11}
