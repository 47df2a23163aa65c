"""Evaluation (layer 5): datasets, metrics and the ``eval homography`` / ``eval pose`` commands.

* :mod:`lightgluestick.eval.datasets`: loaders returning :class:`EvalPair` lists (:data:`DATASETS`).
* :mod:`lightgluestick.eval.metrics`: precision / recall, pooled AP, error AUC.
* :mod:`lightgluestick.eval.run`: :func:`evaluate_homography`, :func:`evaluate_pose`,
  :func:`format_markdown`, and the command-line entry points ``main_homography`` / ``main_pose``.
* :mod:`lightgluestick.eval.suite`: :func:`run_suite`, the no-regression suite (``eval suite``).

Names are imported lazily, so ``import lightgluestick.eval`` loads nothing heavy.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "EvalPair": "datasets", "LineGT": "datasets", "DATASETS": "datasets", "load_dataset": "datasets",
    "DatasetNotFoundError": "datasets",
    "evaluate_homography": "run", "evaluate_pose": "run", "format_markdown": "run",
    "main_homography": "run", "main_pose": "run", "METHODS": "run",
    "run_suite": "suite", "main_suite": "suite",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
