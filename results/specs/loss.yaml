# SOE-Net paper, Table 4 (label tab: loss): SOE-Net trained with different losses, Oxford.
name: loss
aliases: [losses, table4, table-4]
title: "Table 4: SOE-Net trained with the lazy quadruplet and the HPHN quadruplet loss, Oxford RobotCar"
source: "Xia et al., SOE-Net, CVPR 2021, Table 4"
protocol: baseline
datasets: [oxford]
metrics: [recall_at_1pct, recall_at_1]
rows: [variant]
row_label: Loss
columns: [metric]
variants:
  - {label: Lazy quadruplet, method: soe, set: [loss.name=lazy_quadruplet]}
  - {label: HPHN quadruplet, method: soe, set: [loss.name=hphn_quadruplet]}
reported:
  Lazy quadruplet: {recall_at_1pct: {oxford: 93.41}, recall_at_1: {oxford: 84.20}}
  HPHN quadruplet: {recall_at_1pct: {oxford: 96.40}, recall_at_1: {oxford: 89.37}}
