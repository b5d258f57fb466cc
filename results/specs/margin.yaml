# SOE-Net paper, Table 6 (label tab: margin analysis): the margin of the HPHN quadruplet loss.
name: margin
aliases: [margins, table6, table-6]
title: "Table 6: margin of the HPHN quadruplet loss, SOE-Net on Oxford RobotCar"
source: "Xia et al., SOE-Net, CVPR 2021, Table 6"
protocol: baseline
datasets: [oxford]
metrics: [recall_at_1pct, recall_at_1]
rows: [variant]
row_label: Margin
columns: [metric]
variants:
  - {label: "0.4", method: soe, set: [loss.margin=0.4]}
  - {label: "0.5", method: soe, set: [loss.margin=0.5]}
  - {label: "0.6", method: soe, set: [loss.margin=0.6]}
  - {label: "0.7", method: soe, set: [loss.margin=0.7]}
reported:
  "0.4": {recall_at_1pct: {oxford: 95.87}, recall_at_1: {oxford: 88.84}}
  "0.5": {recall_at_1pct: {oxford: 96.40}, recall_at_1: {oxford: 89.37}}
  "0.6": {recall_at_1pct: {oxford: 96.23}, recall_at_1: {oxford: 89.30}}
  "0.7": {recall_at_1pct: {oxford: 95.63}, recall_at_1: {oxford: 88.46}}
