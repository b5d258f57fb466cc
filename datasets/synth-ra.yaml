# Synthetic stand-in for the Residential Area (R.A.) (`prbench synth`, prbench/data/synthetic/):
# procedural residential streets (rows of detached houses of a few repeated designs behind front
# gardens, hedges, fences, walls, street trees and bushes) driven 5 times over three months of
# fictional dates (2087) with a spinning 16-beam scanner, in its own local frame (northing
# ~3.54e5, easting ~1.52e5). Same folders, CSVs, radii and protocol roles as residential.yaml.
#
# Runs: the full size has run1..5; the smaller sizes (`prbench synth --size`) keep the first ones
# (cpu: run1..4, smoke: run1..3), a prefix of the lists below (the rule
# prbench.data.layout.card_runs applies to synthetic cards).
name: synth-ra
aliases: [synthetic-residential]
title: Synthetic Residential Area (houses and gardens)
base: _synthetic.yaml
twin_of: residential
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
test_region:
  # 300 m x 300 m boxes (half_width 150) on the route, placed so that about 41 % (smoke), 32 %
  # (cpu) and 27 % (full) of the route,
  # and so of the test submaps, lie in them (tests/test_synth_cards.py, test_synth_tree.py check it)
  centres:
    - [352937.919609, 151672.321737]
    - [353073.900565, 151172.877734]
    - [353573.978426, 152054.619665]
