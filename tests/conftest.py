"""Shared test configuration. Fixtures live in one module per area, loaded here:
fixtures_data (hand-built benchmark trees), fixtures_synth (the synthetic smoke tree),
fixtures_train (trained smoke models), fixtures_models (the model tests' thread setting)."""

import os

os.environ.setdefault("PRBENCH_NO_PROGRESS", "1")

pytest_plugins = ["fixtures_data", "fixtures_synth", "fixtures_train", "fixtures_models"]
