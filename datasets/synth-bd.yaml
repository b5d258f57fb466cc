# Synthetic stand-in for the Business District (B.D.) (`prbench synth`, prbench/data/synthetic/):
# a procedural business district (podiums with towers up to 150 m, wide avenues of two lanes per
# direction, plazas, poles) driven 5 times over three months of fictional dates (2087) with a
# spinning 16-beam scanner, in its own local frame (northing ~3.79e5, easting ~1.47e5).
# Test-only like business.yaml: never used for training, no test boxes, so every submap is a
# query.
#
# Runs: the full size has run1..5; the smaller sizes (`prbench synth --size`) keep the first ones
# (cpu: run1..4, smoke: run1..3), a prefix of the lists below (the rule
# prbench.data.layout.card_runs applies to synthetic cards).
name: synth-bd
aliases: [synthetic-business]
title: Synthetic Business District (towers)
base: _synthetic.yaml
twin_of: business
folder: inhouse_datasets
official_name: business
run_pattern: '^business_run\d+$'
official_run_count: 5
submaps:
  train: {folder: pointcloud_25m_10, csv: pointcloud_centroids_10.csv}
  test: {folder: pointcloud_25m_25, csv: pointcloud_centroids_25.csv}
runs:
  train: []
  test: [business_run1, business_run2, business_run3, business_run4, business_run5]
test_region:
  centres: []   # no boxes: every submap is a query
