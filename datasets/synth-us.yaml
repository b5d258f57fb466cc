# Synthetic stand-in for the University Sector (U.S.) (`prbench synth`, prbench/data/synthetic/):
# a procedural campus (large faculty buildings set back behind lawns, groups of trees, parking
# lots, two lanes per direction) driven 5 times over three months of fictional dates (2087) with a
# spinning 16-beam scanner, in its own local frame (northing ~3.70e5, easting ~1.34e5; the three
# in-house worlds are more than 10 km apart, so the refine protocol's single KD-tree never mixes
# them). Same folders, CSVs, radii and protocol roles as university.yaml.
#
# Runs: the full size has run1..5; the smaller sizes (`prbench synth --size`) keep the first ones
# (cpu: run1..4, smoke: run1..3), a prefix of the lists below (the rule
# prbench.data.layout.card_runs applies to synthetic cards).
name: synth-us
aliases: [synthetic-university]
title: Synthetic University Sector (campus)
base: _synthetic.yaml
twin_of: university
folder: inhouse_datasets
official_name: university
run_pattern: '^university_run\d+$'
official_run_count: 5
submaps:
  train: {folder: pointcloud_25m_10, csv: pointcloud_centroids_10.csv}
  test: {folder: pointcloud_25m_25, csv: pointcloud_centroids_25.csv}
runs:
  train: [university_run1, university_run2, university_run3, university_run4, university_run5]
  test: [university_run1, university_run2, university_run3, university_run4, university_run5]
test_region:
  # 300 m x 300 m boxes (half_width 150) on the route, placed so that about 41 % (smoke), 32 %
  # (cpu) and 27 % (full) of the route,
  # and so of the test submaps, lie in them (tests/test_synth_cards.py, test_synth_tree.py check it)
  centres:
    - [370248.463241, 133478.785416]
    - [370923.636998, 133434.855821]
    - [370127.732816, 133117.622659]
