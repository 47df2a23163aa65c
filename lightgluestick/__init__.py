"""lightgluestick: joint point and line-segment matching (LightGlueStick, ICCV 2025 Workshops).

What a user of the API needs, imported lazily so that ``import lightgluestick`` stays cheap:

* :class:`LightGlueStick`: the matcher (the official input dict in, the official outputs out);
  ``LightGlueStick(features="aliked")`` loads the default weights, ``LightGlueStick(conf_dict)`` is the
  official constructor (also at ``lightgluestick.lightgluestick``, docs/official.md); :func:`pad_batch` batches pairs;
* :class:`Pipeline` / :class:`MatchResult`: two images in, point and line matches out; :func:`load_image`;
* :class:`Frontend` / :class:`FrontendConfig`: one image in, its :class:`Wireframe` out;
* :func:`estimate_homography`: hybrid point + line RANSAC; :mod:`viz2d`: pictures.

Everything else is imported from its stage: ``lightgluestick.lines``, ``lightgluestick.features``,
``lightgluestick.geometry``, ``lightgluestick_lab.gt``, ``lightgluestick_lab.eval``, ... (docs/architecture.md).
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "LightGlueStick": "lightgluestick.matching",
    "pad_batch": "lightgluestick.matching",
    "Pipeline": "lightgluestick.pipeline",
    "MatchResult": "lightgluestick.pipeline",
    "load_image": "lightgluestick.io",
    "Frontend": "lightgluestick.frontend",
    "FrontendConfig": "lightgluestick.frontend",
    "Wireframe": "lightgluestick.types",
    "estimate_homography": "lightgluestick.geometry",
}
_MODULES = ("viz2d",)

__all__ = sorted(_EXPORTS) + list(_MODULES) + ["__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    if name in _MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'lightgluestick' has no attribute {name!r}")
