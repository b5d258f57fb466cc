# Shared by the synthetic stand-ins synth-oxford, synth-us, synth-ra and synth-bd (`prbench synth`,
# prbench/data/synthetic/): the facts of the PointNetVLAD benchmark (_pointnetvlad.yaml: CSV
# columns, 4096-point .bin, 150 m box half-width, radii), with the data marked synthetic.
# Each card has `twin_of:` its real set (whose card names it back as `twin:`), and one profile
# per generation size (smoke, cpu, full) stating the runs of that size by name.
base: _pointnetvlad.yaml
source: synthetic
