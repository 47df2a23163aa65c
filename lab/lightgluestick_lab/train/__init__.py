"""Training (layer 6): homography pairs, feature cache, losses, loop, recipes.

* :class:`~lightgluestick_lab.train.data.HomographyPairs`: seeded pairs of random warps of one image (§1.1),
  with the "lg" photometric augmentation on kornia (:mod:`lightgluestick_lab.train.augment`).
* :func:`~lightgluestick_lab.train.export.export_cache` / :class:`~lightgluestick_lab.train.dataset.CachedPairs`:
  the frozen front-end's wireframes + GT of a fixed pair set in an HDF5 file (padded examples and
  :func:`collate`: :mod:`~lightgluestick_lab.train.examples`; the file layout, row files and recovery:
  :mod:`~lightgluestick_lab.train.rows`).
* :func:`~lightgluestick_lab.train.loss.matcher_loss`: balanced NLL over all layers + confidence (§1.4).
* :class:`~lightgluestick_lab.train.loop.Trainer` (optimiser and lr rule: :mod:`~lightgluestick_lab.train.optim`;
  checkpoints, RNG states and the initial model: :mod:`~lightgluestick_lab.train.checkpoint`),
  :class:`~lightgluestick_lab.train.config.TrainConfig`, recipes ``recipes/cpu.yaml`` and ``recipes/gpu.yaml``.
* Commands (``add_arguments(parser)`` / ``run(args)``, wired by :mod:`lightgluestick.cli`):
  :mod:`~lightgluestick_lab.train.export` (``lightgluestick train export``) and :mod:`~lightgluestick_lab.train.fit`
  (``lightgluestick train fit``).
* :func:`~lightgluestick_lab.train.loss.distillation_loss` (teacher: :mod:`lightgluestick_lab.train.distill`),
  per-batch keypoint budgets (:mod:`lightgluestick_lab.train.budget`), calibrated thresholds
  (:mod:`lightgluestick_lab.train.calibrate`, ``lightgluestick train calibrate``).

Section numbers (§1.1, §1.4) are those of ``docs/reference.md``.

Imports are lazy: ``import lightgluestick_lab.train`` costs nothing until a name is used.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "HomographyPairs": "lightgluestick_lab.train.data",
    "image_list": "lightgluestick_lab.train.data",
    "line_images_split": "lightgluestick_lab.train.data",
    "LGAugmentation": "lightgluestick_lab.train.augment",
    "export_cache": "lightgluestick_lab.train.export",
    "export_split": "lightgluestick_lab.train.export",
    "CachedPairs": "lightgluestick_lab.train.dataset",
    "OnlineExamples": "lightgluestick_lab.train.dataset",
    "make_pipeline": "lightgluestick_lab.train.dataset",
    "collate": "lightgluestick_lab.train.examples",
    "make_example": "lightgluestick_lab.train.examples",
    "CacheWarning": "lightgluestick_lab.train.rows",
    "invalid_rows": "lightgluestick_lab.train.rows",
    "nll_loss": "lightgluestick_lab.train.loss",
    "matcher_loss": "lightgluestick_lab.train.loss",
    "confidence_loss": "lightgluestick_lab.train.loss",
    "TrainConfig": "lightgluestick_lab.train.config",
    "load_config": "lightgluestick_lab.train.config",
    "Trainer": "lightgluestick_lab.train.loop",
    "build_model": "lightgluestick_lab.train.checkpoint",
    "ExpLR": "lightgluestick_lab.train.optim",
    "lr_factors": "lightgluestick_lab.train.optim",
    "calibrate_thresholds": "lightgluestick_lab.train.calibrate",
    "select_threshold": "lightgluestick_lab.train.calibrate",
    "distillation_loss": "lightgluestick_lab.train.loss",
    "apply_keypoint_budget": "lightgluestick_lab.train.budget",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lightgluestick_lab.train' has no attribute {name!r}")
