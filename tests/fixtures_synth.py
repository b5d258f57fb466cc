"""Fixtures for the synth tests (see conftest.py)."""
