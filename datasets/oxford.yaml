# Oxford RobotCar, 45 full and partial runs of a route through Oxford's city centre (UTM metres).
name: oxford
aliases: [oxford-robotcar, robotcar]
title: Oxford RobotCar
base: _pointnetvlad.yaml
twin: synth-oxford
folder: oxford                       # benchmark_datasets/oxford/<run>/
official_name: oxford                # prefix of oxford_evaluation_{database,query}.pickle
run_pattern: '^\d{4}-\d{2}-\d{2}-\d{2}-\d{2}-\d{2}$'
official_run_count: 45
submaps:
  train: {folder: pointcloud_20m_10overlap, csv: pointcloud_locations_20m_10overlap.csv}
  test: {folder: pointcloud_20m, csv: pointcloud_locations_20m.csv}
runs:
  # generate_training_tuples_{baseline,refine}.py: range(len(all_folders)-1), i.e. every run but
  # the last in sorted order, which is 2015-11-13-10-28-08 (also a test run). prbench says it by name.
  train: {all_except: [2015-11-13-10-28-08]}
  official_train_positions: all_but_last
  # generate_test_sets.py index_list = [5,6,7,9,10,11,12,13,14,15,16,17,18,19,22,24,31,32,33,38,39,43,44]
  # into the sorted 45 runs; by name (Suoivy/LPD-net#1):
  test:
    - 2014-11-14-16-34-33
    - 2014-11-18-13-20-12
    - 2014-12-02-15-30-08
    - 2014-12-09-13-21-02
    - 2014-12-10-18-10-50
    - 2014-12-12-10-45-15
    - 2014-12-16-09-14-09
    - 2014-12-16-18-44-24
    - 2015-02-03-08-45-10
    - 2015-02-10-11-58-05
    - 2015-02-13-09-16-26
    - 2015-02-17-14-42-12
    - 2015-03-10-14-18-10
    - 2015-03-17-11-08-44
    - 2015-05-19-14-06-38
    - 2015-06-09-15-06-29
    - 2015-08-12-15-04-18
    - 2015-08-13-16-02-58
    - 2015-08-14-14-54-57
    - 2015-08-28-09-50-22
    - 2015-10-30-13-52-14
    - 2015-11-12-11-22-05
    - 2015-11-13-10-28-08
  # the official positions of the test runs in the sorted listing, used only to warn when a tree
  # would make the official scripts pick different runs (an extra or missing folder)
  official_test_positions: [5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 22, 24, 31, 32, 33, 38, 39, 43, 44]
test_region:
  centres:   # [northing, easting], p1..p4
    - [5735712.768124, 620084.402381]
    - [5735611.299219, 620540.270327]
    - [5735237.358209, 620543.094379]
    - [5734749.303802, 619932.693364]
