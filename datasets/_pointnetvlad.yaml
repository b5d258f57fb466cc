# Facts shared by the four sets of the PointNetVLAD benchmark (Uy & Lee, CVPR 2018), as the
# official scripts (mikacuy/pointnetvlad: generating_queries/*.py) use them.
# Reference: shared/reference/benchmark-and-methods.md §1-§3. Each dataset card has `base:` this.
source: real
# CSV header of every pointcloud_locations_*.csv / pointcloud_centroids_*.csv (MATLAB '%s,%f,%f');
# `timestamp` is the .bin file stem.
columns: [timestamp, northing, easting]
# .bin = 4096 x 3 little-endian float64 (98,304 bytes), row = point, normalised to [-1, 1]
points_per_submap: 4096
# Keys of a dataset card (beside name/aliases/title/twin):
#   folder, run_pattern       runs live in <root>/<folder>/<run>/, run folders match run_pattern
#   submaps.{train,test}      {folder, csv} of each split inside a run folder
#   runs.{train,test}         run names (evaluation order), or {all_except: [names]}: every run
#                             folder matching run_pattern but those, in sorted order
#   runs.official_{train,test}_positions
#                             the positions the official scripts use in sorted(os.listdir(<folder>))
#                             (a list, or all_but_last for range(len - 1)); only used to warn when a
#                             tree would make that positional selection pick other runs
#   queries                   evaluation queries: in_test_region (rows strictly inside a box) or all
#                             (every row, as generate_test_sets.py does for business); default:
#                             all when test_region.centres is empty, else in_test_region
test_region:
  # x_width = y_width = 150: a row is in the test region iff for some centre p
  # p[0]-150 < northing < p[0]+150 and p[1]-150 < easting < p[1]+150 (strict)
  half_width: 150.0
  centres: []
radii:
  positive: 10.0          # baseline training positives (KDTree.query_radius r=10, self excluded)
  refine_positive: 12.5   # refine training positives (generate_training_tuples_refine.py)
  negative: 50.0          # negatives: everything not within 50 m
  evaluation: 25.0        # evaluation true neighbours (generate_test_sets.py, r=25)
