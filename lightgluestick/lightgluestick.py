"""The official import path of the matcher: ``from lightgluestick.lightgluestick import LightGlueStick``.

The same class as :class:`lightgluestick.LightGlueStick` and :class:`lightgluestick.matching.LightGlueStick`;
``LightGlueStick(conf)`` with a dict is the official constructor (``docs/official.md``):

>>> from lightgluestick.lightgluestick import LightGlueStick
>>> net = LightGlueStick({"weights": "path/to/lightgluestick.tar", "depth_confidence": 0.95}).eval()
>>> out = net(data)   # the official input dict; out["matches0"], out["line_matches0"], ...
"""

from __future__ import annotations

from .matching import LightGlueStick
from .matching.official import OFFICIAL_CONF, OFFICIAL_DEFAULT_CONF, OFFICIAL_URL

__all__ = ["LightGlueStick", "OFFICIAL_CONF", "OFFICIAL_DEFAULT_CONF", "OFFICIAL_URL"]
