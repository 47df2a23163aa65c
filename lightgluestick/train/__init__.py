"""Training (layer 6): homography pairs, feature cache, losses, loop, recipes.

* :class:`~lightgluestick.train.data.HomographyPairs`: seeded pairs of random warps of one image (§1.1),
  with the "lg" photometric augmentation on kornia (:mod:`lightgluestick.train.augment`).
* :func:`~lightgluestick.train.export.export_cache` / :class:`~lightgluestick.train.dataset.CachedPairs`:
  the frozen front-end's wireframes + GT of a fixed pair set in an HDF5 file (padded examples and
  :func:`collate`: :mod:`~lightgluestick.train.examples`; the file layout, row files and recovery:
  :mod:`~lightgluestick.train.rows`).
* :func:`~lightgluestick.train.loss.matcher_loss`: balanced NLL over all layers + confidence (§1.4).
* :class:`~lightgluestick.train.loop.Trainer` (optimiser and lr rule: :mod:`~lightgluestick.train.optim`;
  checkpoints, RNG states and the initial model: :mod:`~lightgluestick.train.checkpoint`),
  :class:`~lightgluestick.train.config.TrainConfig`, recipes ``recipes/cpu.yaml`` and ``recipes/gpu.yaml``.
* Commands (``add_arguments(parser)`` / ``run(args)``, wired by :mod:`lightgluestick.cli`):
  :mod:`~lightgluestick.train.export` (``lightgluestick train export``) and :mod:`~lightgluestick.train.fit`
  (``lightgluestick train fit``).
* :func:`~lightgluestick.train.loss.distillation_loss` (teacher: :mod:`lightgluestick.train.distill`),
  per-batch keypoint budgets (:mod:`lightgluestick.train.budget`), calibrated thresholds
  (:mod:`lightgluestick.train.calibrate`, ``lightgluestick train calibrate``).

Section numbers (§1.1, §1.4) are those of ``docs/reference.md``.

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
    "export_cache": "lightgluestick.train.export",
    "export_split": "lightgluestick.train.export",
    "CachedPairs": "lightgluestick.train.dataset",
    "OnlineExamples": "lightgluestick.train.dataset",
    "make_pipeline": "lightgluestick.train.dataset",
    "collate": "lightgluestick.train.examples",
    "make_example": "lightgluestick.train.examples",
    "CacheWarning": "lightgluestick.train.rows",
    "invalid_rows": "lightgluestick.train.rows",
    "nll_loss": "lightgluestick.train.loss",
    "matcher_loss": "lightgluestick.train.loss",
    "confidence_loss": "lightgluestick.train.loss",
    "TrainConfig": "lightgluestick.train.config",
    "load_config": "lightgluestick.train.config",
    "Trainer": "lightgluestick.train.loop",
    "build_model": "lightgluestick.train.checkpoint",
    "ExpLR": "lightgluestick.train.optim",
    "lr_factors": "lightgluestick.train.optim",
    "calibrate_thresholds": "lightgluestick.train.calibrate",
    "select_threshold": "lightgluestick.train.calibrate",
    "distillation_loss": "lightgluestick.train.loss",
    "apply_keypoint_budget": "lightgluestick.train.budget",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lightgluestick.train' has no attribute {name!r}")
