"""Hand-made ``features.h5`` files in extract's layout (random nodes and descriptors, so that no image has
to be decoded), and a reader of every dataset of an HDF5 file."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from lightgluestick.collection import FEATURES_FORMAT

FEATURES_CONFIG = {"frontend": {"features": "aliked", "official": False, "max_keypoints": 64}, "descriptor_dim": 128}


def feature_image(n: int, seed: int, w: int = 320, h: int = 240, lines: int = 6):
    """One image of extract's layout: ``n`` nodes (the first ``2 * lines`` are junctions), random."""
    rng = np.random.default_rng(seed)
    kp = (rng.random((n, 2)) * [w - 1, h - 1]).astype(np.float32)
    desc = rng.standard_normal((128, n)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=0, keepdims=True)
    ji = np.arange(2 * lines, dtype=np.int32).reshape(lines, 2)
    return {
        "datasets": {
            "keypoints": kp, "descriptors": desc, "scores": rng.random(n).astype(np.float32),
            "image_size": np.array([w, h], np.int32), "lines": kp[ji].astype(np.float32),
            "line_scores": rng.random(lines).astype(np.float32), "lines_junc_idx": ji,
            "matcher_keypoints": kp.copy(), "matcher_image_size": np.array([w, h], np.int32),
        },
        "attrs": {"num_junctions": 2 * lines, "matcher_image_size": np.array([w, h], np.int32),
                  "scale": np.array([1.0, 1.0])},
    }


def write_features(path: Path, images: dict) -> Path:
    """A features.h5 of ``{name: feature_image(...)}`` (extract's file attributes)."""
    with h5py.File(path, "w") as f:
        f.attrs["format"] = FEATURES_FORMAT
        f.attrs["config"] = json.dumps(FEATURES_CONFIG, sort_keys=True)
        for name, img in images.items():
            g = f.create_group(name)
            for k, v in img["datasets"].items():
                g.create_dataset(k, data=v)
            for k, v in img["attrs"].items():
                g.attrs[k] = v
    return path


def feature_scene(n: int = 4, nodes: int = 48):
    """``n`` random images ``v0.jpg``, ``v1.jpg``, ... of ``nodes`` nodes each."""
    return {f"v{i}.jpg": feature_image(nodes, seed=i) for i in range(n)}


def read_datasets(path):
    """``{group path: {dataset: array}}`` of an HDF5 file."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out.setdefault(obj.parent.name.strip("/"), {})[obj.name.rsplit("/", 1)[1]] = obj[()]
        f.visititems(visit)
    return out
