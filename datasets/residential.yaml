# Residential Area (R.A.), in-house set of the PointNetVLAD benchmark: 5 runs of residential
# streets (local metric frame). No generation code is released.
name: residential
aliases: [ra, r.a., residential-area]
title: Residential Area (R.A.)
base: _pointnetvlad.yaml
twin: synth-ra
folder: inhouse_datasets
official_name: residential
run_pattern: '^residential_run\d+$'
official_run_count: 5
submaps:
  train: {folder: pointcloud_25m_10, csv: pointcloud_centroids_10.csv}
  test: {folder: pointcloud_25m_25, csv: pointcloud_centroids_25.csv}
runs:
  train: [residential_run1, residential_run2, residential_run3, residential_run4, residential_run5]
  test: [residential_run1, residential_run2, residential_run3, residential_run4, residential_run5]
  # range(5,10) of sorted(os.listdir('inhouse_datasets/')) in generate_test_sets.py, and the first
  # half of range(5,15) in generate_training_tuples_refine.py
  official_train_positions: [5, 6, 7, 8, 9]
  official_test_positions: [5, 6, 7, 8, 9]
test_region:
  centres:   # p8..p10
    - [360895.486453, 144999.915143]
    - [362357.024536, 144894.825301]
    - [361368.907155, 145209.663042]
