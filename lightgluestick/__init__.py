"""lightgluestick: joint point and line-segment matching (LightGlueStick, ICCV 2025).

One public entry point per stage, imported lazily so that ``import lightgluestick`` stays cheap:

* :class:`LightGlueStick` (matching), :class:`Pipeline` / :class:`MatchResult` (two images in),
* :func:`extractor` (point features), :func:`detect_lines` (LSD), :func:`build_wireframe`,
* :func:`estimate_homography` (hybrid point+line RANSAC).
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "LightGlueStick": "lightgluestick.matching",
    "Pipeline": "lightgluestick.pipeline",
    "MatchResult": "lightgluestick.pipeline",
    "extractor": "lightgluestick.features",
    "detect_lines": "lightgluestick.lines",
    "build_wireframe": "lightgluestick.lines",
    "estimate_homography": "lightgluestick.geometry",
    "Features": "lightgluestick.types",
    "Lines": "lightgluestick.types",
    "Wireframe": "lightgluestick.types",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lightgluestick' has no attribute {name!r}")
