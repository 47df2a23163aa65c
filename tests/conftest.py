"""Shared test fixtures: where the shared data and the parity fixtures live; a small image pair on disk.

``$LIGHTGLUESTICK_SHARED`` (default: ``../shared`` next to the repository root)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/_parity.py, shared by the sub-folders
SHARED = Path(os.environ.get("LIGHTGLUESTICK_SHARED", REPO.parent / "shared"))
FIXTURES = SHARED / "fixtures"
DATA = SHARED / "data"

torch.set_num_threads(min(2, torch.get_num_threads()))


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data not found: {path} (set LIGHTGLUESTICK_SHARED)")
    return path


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return _need(SHARED)


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    return _need(FIXTURES)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return _need(DATA)


@pytest.fixture
def pair(tmp_path):
    """Two small textured images written to disk (a shifted crop of one pattern)."""
    cv2 = pytest.importorskip("cv2")
    import numpy as np

    rng = np.random.default_rng(3)
    base = cv2.GaussianBlur((rng.random((200, 260)) * 255).astype(np.uint8), (0, 0), 2)
    cv2.rectangle(base, (40, 40), (180, 150), 255, 3)
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(a), base[:160, :220])
    cv2.imwrite(str(b), base[10:170, 12:232])
    return a, b
