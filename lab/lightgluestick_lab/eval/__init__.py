"""Evaluation: datasets, metrics and the ``eval homography`` / ``eval pose`` commands.

* :mod:`lightgluestick_lab.eval.datasets`: loaders returning :class:`EvalPair` lists (:data:`DATASETS`).
* :mod:`lightgluestick_lab.eval.metrics`: precision / recall, pooled AP, error AUC.
* :mod:`lightgluestick_lab.eval.protocol`: what the evaluations share (methods, extraction, RANSAC, options).
* :mod:`lightgluestick_lab.eval.homography`: :func:`evaluate_homography` (``eval homography``).
* :mod:`lightgluestick_lab.eval.pose`: :func:`evaluate_pose` (``eval pose``).
* :mod:`lightgluestick_lab.eval.report`: :func:`format_markdown`, ``results.json`` and the plots.
* :mod:`lightgluestick_lab.eval.suite`: :func:`run_suite`, the no-regression suite (``eval suite``).

Each command module has ``add_arguments(parser)`` and ``run(args) -> int``, wired by
:mod:`lightgluestick.cli`.

Names are imported lazily, so ``import lightgluestick_lab.eval`` loads nothing heavy.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "EvalPair": "datasets", "LineGT": "datasets", "DATASETS": "datasets", "load_dataset": "datasets",
    "DatasetNotFoundError": "datasets",
    "evaluate_homography": "homography", "evaluate_pose": "pose", "format_markdown": "report",
    "METHODS": "protocol", "EvalUsageError": "protocol",
    "run_suite": "suite",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
