# SOE-Net paper, Table 3 (label table:SOE): "All networks are trained with lazy quadruplet loss".
name: ablation
aliases: [table3, table-3]
title: "Table 3: ablation of the self-attention unit (S) and the PointOE module (OE) on Oxford RobotCar"
source: "Xia et al., SOE-Net, CVPR 2021, Table 3"
protocol: baseline
datasets: [oxford]
metrics: [recall_at_1pct, recall_at_1]
rows: [variant]
row_label: Method
columns: [metric]
variants:
  # every variant with the lazy quadruplet loss, as the paper states; the loss is set explicitly so
  # that a card whose default differs cannot slip into this table
  - {label: PN_VLAD, method: pn_vlad, set: [loss.name=lazy_quadruplet]}
  - {label: PN++_VLAD, method: pnpp_vlad, set: [loss.name=lazy_quadruplet]}
  - {label: PCAN, method: pcan, set: [loss.name=lazy_quadruplet]}
  - {label: PN_VLAD-S, method: pn_vlad_s, set: [loss.name=lazy_quadruplet]}
  - {label: PN_VLAD-OE, method: pn_vlad_oe, set: [loss.name=lazy_quadruplet]}
  - {label: PN_VLAD-SOE, method: pn_vlad_soe, set: [loss.name=lazy_quadruplet]}
# what the paper's ablation reads off (first minus second): S on, OE on, both against one
comparisons:
  - [PN_VLAD-S, PN_VLAD]
  - [PN_VLAD-OE, PN_VLAD]
  - [PN_VLAD-SOE, PN_VLAD-S]
  - [PN_VLAD-SOE, PN_VLAD-OE]
  - [PCAN, PN_VLAD]
reported:
  PN_VLAD: {recall_at_1pct: {oxford: 81.01}, recall_at_1: {oxford: 62.76}}
  PN++_VLAD: {recall_at_1pct: {oxford: 89.10}, recall_at_1: {oxford: 76.23}}
  PCAN: {recall_at_1pct: {oxford: 83.81}, recall_at_1: {oxford: 69.05}}
  PN_VLAD-S: {recall_at_1pct: {oxford: 86.71}, recall_at_1: {oxford: 73.03}}
  PN_VLAD-OE: {recall_at_1pct: {oxford: 92.20}, recall_at_1: {oxford: 82.21}}
  PN_VLAD-SOE: {recall_at_1pct: {oxford: 93.41}, recall_at_1: {oxford: 84.20}}
