"""An example prbench plugin: a new aggregator (GeM pooling), a new loss (batch-hard triplet) and a
method card that uses them (PN_GeM = PointNetVLAD's backbone with GeM instead of NetVLAD).

Nothing here imports torch at import time: prbench imports ``prbench_gem.register`` when a
registry first needs its plugins, and reads the card folder below.
"""

from pathlib import Path

#: the folder of method cards this plugin adds (entry point ``prbench.methods``)
METHOD_CARDS = Path(__file__).resolve().parent / "cards" / "methods"
