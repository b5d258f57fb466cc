"""Fixtures for the data tests (see conftest.py)."""
