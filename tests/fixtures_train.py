"""Fixtures for the train tests (see conftest.py)."""
