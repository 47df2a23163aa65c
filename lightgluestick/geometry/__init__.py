"""Geometry (numpy / torch / scipy / OpenCV only; knows nothing of models).

* :mod:`.homography`: warping, Hartley normalisation, the point + line incidence DLT, residuals,
  corner error;
* :mod:`.ransac`: :func:`estimate_homography`, hybrid point + line LO-MSAC, built from :mod:`.problem`
  (residuals, cost, fits), :mod:`.search` (sampling, solvers, local optimisation) and :mod:`.success`
  (the success rule);
* :mod:`.sampling`: random homographies for synthetic pairs;
* :mod:`.pose`: :func:`pose_from_homography`, :func:`relative_pose_error`.
"""

from .homography import (
                         corner_error,
                         line_transfer_error,
                         normalize_points,
                         point_transfer_error,
                         solve_homography_dlt,
                         sym_transfer_error,
                         warp_lines,
                         warp_points,
)
from .pose import pose_from_homography, relative_pose_error, rotation_error, translation_angle_error
from .ransac import estimate_homography

__all__ = [
    "corner_error", "estimate_homography", "line_transfer_error", "normalize_points", "point_transfer_error",
    "pose_from_homography", "relative_pose_error", "rotation_error", "solve_homography_dlt",
    "sym_transfer_error", "translation_angle_error", "warp_lines", "warp_points",
]
