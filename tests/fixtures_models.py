"""Fixtures for the model tests (see conftest.py)."""

from __future__ import annotations

import pytest


@pytest.fixture
def one_thread():
    """Run a test on one intra-op thread: the model tests are many small ops, which a second
    OpenMP thread only slows down (badly so on a loaded 2-core CI machine)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
