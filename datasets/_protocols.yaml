# Training/evaluation protocols of the PointNetVLAD benchmark, as data (reference §2).
# A protocol names real datasets; with --synthetic each name maps to its card's `twin`.
#
# Rule shared by both: a training-folder row that lies inside the test region of ANY training
# dataset of the protocol is not a training tuple (baseline: Oxford's p1-p4; refine: p1-p10, which
# in effect means each set's own boxes because the frames never meet).
baseline:
  title: "Baseline: trained on Oxford RobotCar only"
  # generate_training_tuples_baseline.py
  train: [oxford]
  positive_radius: positive        # key into each dataset card's radii: 10 m
  negative_radius: negative        # 50 m
  # validation: the protocol whose validation set this one uses. Baseline keeps the in-region rows
  # of its training folders as test_queries_baseline (one KD-tree over them, same radii): the
  # validation loss printed during training, never used to select a model.
  validation: baseline
  evaluate: [oxford, university, residential, business]
  official_files:
    train: training_queries_baseline.pickle
    validation: test_queries_baseline.pickle
refine:
  title: "Refinement: trained on Oxford RobotCar, U.S. and R.A."
  # generate_training_tuples_refine.py builds one DataFrame in this order: inhouse runs
  # range(5,15) of the sorted listing (residential_run1-5, then university_run1-5), then Oxford;
  # the keys of training_queries_refine.pickle follow it. One KD-tree over all rows.
  train: [residential, university, oxford]
  positive_radius: refine_positive # 12.5 m
  negative_radius: negative        # 50 m
  # in-region rows are dropped; the official refine run is the same training code with only
  # TRAIN_FILE changed, so it still prints its validation loss on test_queries_baseline
  validation: baseline
  evaluate: [oxford, university, residential, business]
  official_files:
    train: training_queries_refine.pickle
