"""Training (layer 6): homography pairs, feature cache, losses, loop, recipes.

* :class:`~lightgluestick.train.data.HomographyPairs`: seeded pairs of random warps of one image (§1.1),
  with the "lg" photometric augmentation on kornia (:mod:`lightgluestick.train.augment`).
* :func:`~lightgluestick.train.cache.export_cache` / :class:`~lightgluestick.train.cache.CachedPairs`:
  the frozen front-end's wireframes + GT of a fixed pair set in an HDF5 file.
* :func:`~lightgluestick.train.loss.matcher_loss`: balanced NLL over all layers + confidence (§1.4).
* :class:`~lightgluestick.train.loop.Trainer`, :class:`~lightgluestick.train.config.TrainConfig`,
  recipes ``recipes/cpu.yaml`` and ``recipes/gpu.yaml``.
* :func:`~lightgluestick.train.loss.distillation_loss` (teacher: :mod:`lightgluestick.train.distill`),
  per-batch keypoint budgets (:mod:`lightgluestick.train.budget`), calibrated thresholds
  (:mod:`lightgluestick.train.calibrate`).
* CLI entry points :func:`main_export` (``lightgluestick train export``), :func:`main_train`
  (``lightgluestick train fit``) and :func:`main_calibrate` (``lightgluestick train calibrate``).

Imports are lazy: ``import lightgluestick.train`` costs nothing until a name is used.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "HomographyPairs": "lightgluestick.train.data",
    "image_list": "lightgluestick.train.data",
    "line_images_split": "lightgluestick.train.data",
    "LGAugmentation": "lightgluestick.train.augment",
    "export_cache": "lightgluestick.train.cache",
    "export_split": "lightgluestick.train.cache",
    "CachedPairs": "lightgluestick.train.cache",
    "collate": "lightgluestick.train.cache",
    "main_export": "lightgluestick.train.cache",
    "nll_loss": "lightgluestick.train.loss",
    "matcher_loss": "lightgluestick.train.loss",
    "confidence_loss": "lightgluestick.train.loss",
    "TrainConfig": "lightgluestick.train.config",
    "load_config": "lightgluestick.train.config",
    "Trainer": "lightgluestick.train.loop",
    "build_model": "lightgluestick.train.loop",
    "main_train": "lightgluestick.train.loop",
    "calibrate_thresholds": "lightgluestick.train.calibrate",
    "select_threshold": "lightgluestick.train.calibrate",
    "main_calibrate": "lightgluestick.train.calibrate",
    "distillation_loss": "lightgluestick.train.loss",
    "apply_keypoint_budget": "lightgluestick.train.budget",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lightgluestick.train' has no attribute {name!r}")
