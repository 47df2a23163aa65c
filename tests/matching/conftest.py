"""Fixtures shared by the matcher tests: the parity fixture folder and one intra-op thread."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="session")
def parity_dir(fixtures_dir):
    d = fixtures_dir / "lightgluestick_parity"
    if not (d / "weights.pt").is_file():
        pytest.skip(f"parity fixtures not found in {d}")
    return d


@pytest.fixture(scope="module")
def one_thread():
    """Small tensors: one intra-op thread avoids OpenMP barrier stalls on a shared machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
