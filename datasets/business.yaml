# Business District (B.D.), in-house set of the PointNetVLAD benchmark: 5 runs among tall
# buildings. Test-only: never used for training (mikacuy/pointnetvlad#20), no test boxes, so every
# B.D. submap is a query (p_dict["business"] = []).
name: business
aliases: [bd, b.d., business-district]
title: Business District (B.D.)
base: _pointnetvlad.yaml
twin: synth-bd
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
  # generate_test_sets.py: range(5) of sorted(os.listdir('inhouse_datasets/'))
  official_test_positions: [0, 1, 2, 3, 4]
test_region:
  centres: []   # no boxes
# generate_test_sets.py special-cases output_name == "business": every row is a query
queries: all
