"""Plain helpers and constants shared by the training tests (their fixtures are in ``conftest.py``)."""

from __future__ import annotations

import cv2
import numpy as np

from lightgluestick_lab.train.config import load_config

SMALL = dict(patch_shape=[160, 120], max_keypoints=64, max_lines=16, device="cpu", progress=False)
N_LAYERS = 4  # the trunk tests' matcher


def _synthetic(seed: int, w: int = 320, h: int = 240) -> np.ndarray:
    """Smooth texture plus filled and outlined rectangles: corners for keypoints, edges for LSD."""
    rng = np.random.default_rng(seed)
    img = (rng.uniform(0.3, 0.7, (h // 8, w // 8, 3)) * 255).astype(np.uint8)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC)
    for _ in range(12):
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        x1, y1 = x0 + int(rng.integers(20, 120)), y0 + int(rng.integers(20, 90))
        colour = tuple(int(v) for v in rng.integers(0, 255, 3))
        cv2.rectangle(img, (x0, y0), (x1, y1), colour, -1 if rng.uniform() < 0.5 else 2)
    return img


def _cfg(tiny, tmp_path, **kw):
    base = dict(train_cache=tiny["cfg"].train_cache, val_cache=tiny["cfg"].val_cache, init="none", n_layers=2,
                batch_size=2, epochs=2, output_dir=str(tmp_path / "run"), **SMALL)
    base.update(kw)
    return load_config(None, base)
