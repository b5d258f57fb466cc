# Synthetic stand-in for Oxford RobotCar (`prbench synth`, prbench/data/synthetic/): a procedural
# city centre (continuous facades of 3-6 storeys, shops, lamp posts, kerb-side parking) whose route
# (7 km at the full size) is driven again and again over 18 months of fictional dates (2081-2082)
# with a push-broom scanner, in a UTM-like frame (northing ~5.72e6, easting ~6.12e5) about 13 km
# from the real Oxford boxes. Same folders, CSVs, radii and protocol roles as oxford.yaml.
#
# Runs, by name (fictional dates; sorted order = date order). The full size has 45 runs (12 of
# them partial), 2081-03-02-15-14-21 ... 2082-07-31-17-39-38. Training, as the official rule
# "every run but the last in sorted order": every run except the last, 2082-07-31-17-39-38.
# Test: the 23 runs at the official test positions of the sorted 45, listed in an order whose
# first runs span the seasons, because the smaller sizes (`prbench synth --size`) keep a prefix
# of this list (the rule prbench.data.layout.card_runs applies to synthetic cards):
#   smoke: its first 4 (and no other run);
#   cpu:   its first 6, plus 2081-03-02-15-14-21, 2081-10-27-12-27-12, 2081-12-17-16-37-58 and
#          2082-03-26-19-24-01 (training only);
#   full:  all of them.
# Every size keeps 2082-07-31-17-39-38. No official_test_positions: the positional selection of
# the official scripts does not apply to this order (nor to the smaller sizes).
name: synth-oxford
aliases: [synthetic-oxford]
title: Synthetic Oxford (city centre)
base: _synthetic.yaml
twin_of: oxford
folder: oxford
official_name: oxford
run_pattern: '^\d{4}-\d{2}-\d{2}-\d{2}-\d{2}-\d{2}$'
official_run_count: 45
submaps:
  train: {folder: pointcloud_20m_10overlap, csv: pointcloud_locations_20m_10overlap.csv}
  test: {folder: pointcloud_20m, csv: pointcloud_locations_20m.csv}
runs:
  train: {all_except: [2082-07-31-17-39-38]}
  test:
    - 2082-07-31-17-39-38
    - 2081-11-12-09-38-25
    - 2082-02-14-11-49-16
    - 2081-04-22-10-53-26
    - 2081-08-08-13-26-26
    - 2082-05-07-19-26-20
    - 2081-04-29-11-45-10
    - 2081-05-17-14-37-51
    - 2081-06-11-18-16-20
    - 2081-06-23-14-33-38
    - 2081-06-29-18-19-52
    - 2081-07-09-12-55-16
    - 2081-07-19-09-14-44
    - 2081-08-23-11-09-49
    - 2081-08-28-14-51-13
    - 2081-09-09-18-23-49
    - 2081-09-23-16-05-19
    - 2081-10-13-12-33-52
    - 2081-11-24-10-46-33
    - 2082-03-02-13-08-32
    - 2082-03-10-09-32-30
    - 2082-05-23-17-45-51
    - 2082-07-15-14-45-43
test_region:
  # 300 m x 300 m boxes (half_width 150) on the route, placed so that about 41 % (smoke), 36 %
  # (cpu) and 29 % (full) of the route,
  # and so of the test submaps, lie in them (tests/test_synth_cards.py, test_synth_tree.py check it)
  centres:
    - [5721185.782155, 611733.706711]
    - [5721536.729627, 611848.207867]
    - [5721521.669720, 611531.953190]
    - [5721863.641833, 611394.508926]
