"""Fixtures of the point-feature tests: small real images and one extractor of each kind per session."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from lightgluestick.weights import WeightsNotFoundError


def read_rgb(path: Path, size) -> torch.Tensor:
    """``[3, H, W]`` float32 in [0, 1], resized to ``size`` = (W, H) with INTER_AREA."""
    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None:
        pytest.skip(f"cannot read {path}")
    im = cv2.resize(im, size, interpolation=cv2.INTER_AREA)[:, :, ::-1]
    return torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1).float() / 255.0


@pytest.fixture(scope="session")
def graf(data_dir) -> torch.Tensor:
    """Oxford graf img1, 320 x 256 (W x H), RGB [3, H, W]."""
    return read_rgb(data_dir / "oxford_affine" / "graf" / "img1.png", (320, 256))


@pytest.fixture(scope="session")
def demo_odd(data_dir) -> torch.Tensor:
    """The demo image DSC_0410 at 250 x 171 (sides not multiples of 8, 16 or 32)."""
    return read_rgb(data_dir / "demo_pair" / "DSC_0410.JPG", (250, 171))


@pytest.fixture(scope="session")
def sp_weights(fixtures_dir) -> Path:
    p = fixtures_dir / "frontend_parity" / "superpoint_weights.pt"
    if not p.is_file():
        pytest.skip(f"missing {p}")
    return p


def _build(name: str, request, **kw):
    from lightgluestick.features import extractor

    if name == "superpoint":
        kw.setdefault("weights", request.getfixturevalue("sp_weights"))
    try:
        return extractor(name, **kw)
    except WeightsNotFoundError as e:
        pytest.skip(f"{name} weights not installed: {e}")


@pytest.fixture(scope="session", params=["aliked", "disk", "superpoint"])
def any_extractor(request):
    """Each extractor with its defaults (max_keypoints 2048; SuperPoint with the random fixture weights)."""
    return _build(request.param, request)


@pytest.fixture(scope="session")
def make_extractor(request):
    """``make_extractor(name, **kw)``: build an extractor, skipping when its weights are absent."""
    return lambda name, **kw: _build(name, request, **kw)
