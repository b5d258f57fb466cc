"""The PointNetVLAD benchmark: the .bin/.csv file contract (files), the data root and run
selection by name (runs), tree validation (validate), the neighbour geometry (neighbours), the
training and evaluation sets (sets), the official pickles (official), building the sets of a tree
(build), the cached entry points and ``prepare`` (prepare), the source of a tree (sources), the
synthetic stand-in (synthetic), torch datasets and tuple sampling (tuples), farthest point
sampling (subsample). ``layout`` (files, runs, validate) and ``queries`` (neighbours, sets,
official, build, prepare) are their former import paths, deprecated."""
