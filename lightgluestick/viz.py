"""Deprecated: the PNG-writing helpers live in :mod:`lightgluestick.viz2d` (``save_lines``,
``save_line_matches``, ``save_point_matches``, ``save_inliers``). This module re-exports them under
their old names for one release."""

from __future__ import annotations

import warnings

from .viz2d import DPI
from .viz2d import save_inliers as plot_inliers
from .viz2d import save_line_matches as plot_line_matches
from .viz2d import save_lines as plot_lines
from .viz2d import save_point_matches as plot_point_matches

warnings.warn("lightgluestick.viz is deprecated: use lightgluestick.viz2d (save_lines, save_line_matches, "
              "save_point_matches, save_inliers)", DeprecationWarning, stacklevel=2)

__all__ = ["plot_lines", "plot_line_matches", "plot_point_matches", "plot_inliers", "DPI"]
