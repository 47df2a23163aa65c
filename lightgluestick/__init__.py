"""lightgluestick: joint point and line-segment matching (LightGlueStick, ICCV 2025).

One public entry point per stage, imported lazily so that ``import lightgluestick`` stays cheap:

* matching: :class:`LightGlueStick` (official input dict in, official outputs out), :func:`pad_batch`;
* two images in: :class:`Pipeline` / :class:`MatchResult`, :func:`load_image`;
* one image in: :class:`Frontend` / :class:`FrontendConfig` (every front-end default);
* front-end stages: :func:`extractor` (ALIKED, DISK, SuperPoint), :func:`detect_lines` (OpenCV LSD or
  pytlsd), :func:`build_wireframe`;
* geometry: :func:`estimate_homography` (hybrid point+line RANSAC), :func:`pose_from_homography`;
* ground truth and metrics: :func:`gt_point_matches_homography`, :func:`gt_line_matches_homography`,
  :class:`APAccumulator`.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    # matching (tensors in, tensors out)
    "LightGlueStick": "lightgluestick.matching",
    "pad_batch": "lightgluestick.matching",
    "build_from_checkpoint": "lightgluestick.matching.lightgluestick",
    "load_matcher": "lightgluestick.matching.lightgluestick",
    "save_checkpoint": "lightgluestick.matching.checkpoints",
    # two images in
    "Pipeline": "lightgluestick.pipeline",
    "MatchResult": "lightgluestick.pipeline",
    "load_image": "lightgluestick.io",
    # front-end (one image in, the wireframe out) and its stages
    "Frontend": "lightgluestick.frontend",
    "FrontendConfig": "lightgluestick.frontend",
    "extractor": "lightgluestick.features",
    "detect_lines": "lightgluestick.lines",
    "LineDetector": "lightgluestick.lines",
    "lines_from_segments": "lightgluestick.lines",
    "merge_endpoints": "lightgluestick.lines",
    "assemble_wireframe": "lightgluestick.lines",
    "build_wireframe": "lightgluestick.lines",
    # geometry
    "estimate_homography": "lightgluestick.geometry",
    "pose_from_homography": "lightgluestick.geometry",
    "corner_error": "lightgluestick.geometry",
    "warp_points": "lightgluestick.geometry",
    # ground truth and metrics
    "gt_point_matches_homography": "lightgluestick.gt",
    "gt_line_matches_homography": "lightgluestick.gt",
    "APAccumulator": "lightgluestick.eval.metrics",
    # types
    "Features": "lightgluestick.types",
    "Lines": "lightgluestick.types",
    "Wireframe": "lightgluestick.types",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lightgluestick' has no attribute {name!r}")
