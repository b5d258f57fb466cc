"""Training tuples and evaluation sets of the PointNetVLAD benchmark: their import path.

The code lives by job in :mod:`prbench.data.neighbours` (test regions, radius neighbours, training
tuples, evaluation neighbours), :mod:`prbench.data.sets` (:class:`TrainingSet`,
:class:`EvaluationSet`, prbench's NPZ format), :mod:`prbench.data.official` (the official pickles),
:mod:`prbench.data.build` (the sets of a validated tree) and :mod:`prbench.data.prepare` (the
cached entry points and ``prepare``); this module re-exports their public names, so that
``from prbench.data.queries import training_set, evaluation_set, load_prepared`` keeps working for
this release, with a DeprecationWarning that names the new modules; nothing in prbench uses it.
"""

import warnings as _warnings

_warnings.warn("prbench.data.queries is deprecated: import from prbench.data.neighbours, .sets, .official, "
               ".build or .prepare (the old path goes in the next release)", DeprecationWarning, stacklevel=2)

from . import official as _official
from .build import build_evaluation_set, build_sets, build_training_set, input_hash, training_places_set
from .neighbours import evaluation_neighbours, in_test_region, radius_neighbours, training_tuples
from .official import (load_official_evaluation, load_official_training, write_official_evaluation,
                       write_official_training)
from .prepare import FORMATS, evaluation_set, prepare, training_set, validation_set
from .sets import FORMAT_VERSION, EvaluationSet, TrainingSet, load_prepared

_unpickle = _official._unpickle

__all__ = [
    # neighbours: the neighbour geometry
    "in_test_region", "radius_neighbours", "training_tuples", "evaluation_neighbours",
    # sets: the two set types and prbench's own format
    "FORMAT_VERSION", "TrainingSet", "EvaluationSet", "load_prepared",
    # official: the official pickles
    "write_official_training", "write_official_evaluation", "load_official_training",
    "load_official_evaluation",
    # build: the sets of a validated tree
    "build_training_set", "build_evaluation_set", "training_places_set", "input_hash", "build_sets",
    # prepare: the cached entry points and prepare
    "FORMATS", "training_set", "validation_set", "evaluation_set", "prepare",
]
