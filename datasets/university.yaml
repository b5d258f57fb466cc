# University Sector (U.S.), in-house set of the PointNetVLAD benchmark: 5 runs of a campus
# (local metric frame, northing ~3.6e5, easting ~1.4e5). No generation code is released.
name: university
aliases: [us, u.s., university-sector]
title: University Sector (U.S.)
base: _pointnetvlad.yaml
twin: synth-us
folder: inhouse_datasets             # benchmark_datasets/inhouse_datasets/university_runN/
official_name: university
run_pattern: '^university_run\d+$'
official_run_count: 5
submaps:
  train: {folder: pointcloud_25m_10, csv: pointcloud_centroids_10.csv}
  test: {folder: pointcloud_25m_25, csv: pointcloud_centroids_25.csv}
runs:
  # refine uses inhouse runs range(5,15) of the sorted listing = residential_run1-5, university_run1-5
  train: [university_run1, university_run2, university_run3, university_run4, university_run5]
  test: [university_run1, university_run2, university_run3, university_run4, university_run5]
  # range(10,15) of sorted(os.listdir('inhouse_datasets/')) in generate_test_sets.py, and the
  # second half of range(5,15) in generate_training_tuples_refine.py
  official_train_positions: [10, 11, 12, 13, 14]
  official_test_positions: [10, 11, 12, 13, 14]
test_region:
  centres:   # p5..p7
    - [363621.292362, 142864.19756]
    - [364788.795462, 143125.746609]
    - [363597.507711, 144011.414174]
