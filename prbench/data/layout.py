"""The PointNetVLAD benchmark tree: the import path of its file contract, runs and validation.

The code lives by job in :mod:`prbench.data.files` (the ``.bin`` and location-CSV contract),
:mod:`prbench.data.runs` (the data root, dataset cards and run selection by name) and
:mod:`prbench.data.validate` (tree validation); this module re-exports their public names, so that
``from prbench.data.layout import read_bin, validate_tree, find_data_root`` keeps working for this
release, with a DeprecationWarning that names the new modules; nothing in prbench uses it.
"""

import warnings as _warnings

_warnings.warn("prbench.data.layout is deprecated: import from prbench.data.files, .runs or .validate "
               "(the old path goes in the next release)", DeprecationWarning, stacklevel=2)

from .files import (BIN_BYTES, BIN_DTYPE, CSV_COLUMNS, POINTS_PER_SUBMAP, parse_locations, read_bin,
                    read_locations, write_bin, write_locations)
from .runs import (DOWNLOAD_LINKS, ROOT_NAME, SPLITS, card_runs, dataset_card, find_data_root,
                   official_selection_warning, run_folders, run_pattern)
from .validate import RunTable, TreeReport, validate_tree

__all__ = [
    # files: the .bin / .csv contract
    "POINTS_PER_SUBMAP", "BIN_DTYPE", "BIN_BYTES", "CSV_COLUMNS", "read_bin", "write_bin",
    "write_locations", "parse_locations", "read_locations",
    # runs: the data root and run selection
    "ROOT_NAME", "SPLITS", "DOWNLOAD_LINKS", "find_data_root", "dataset_card", "run_pattern",
    "run_folders", "card_runs", "official_selection_warning",
    # validate: tree validation
    "RunTable", "TreeReport", "validate_tree",
]
