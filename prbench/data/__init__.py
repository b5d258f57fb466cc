"""The PointNetVLAD benchmark: tree layout and I/O (layout), query/tuple generation (queries),
the synthetic stand-in (synthetic), torch datasets and tuple sampling (tuples)."""
