"""The PointNetVLAD benchmark: the .bin/.csv file contract (files), the data root and run
selection by name (runs), tree validation (validate), query/tuple generation (queries), the
synthetic stand-in (synthetic), torch datasets and tuple sampling (tuples). ``layout`` re-exports
files, runs and validate under their former import path."""
