"""Ground-truth matches for points and line segments.

Labels (``docs/reference.md`` §2): a match index ``>= 0``, :data:`UNMATCHED`
(``-1``) or :data:`IGNORE` (``-2``); all outputs are int64 ``[B, N]`` plus a bool
``[B, N, M]`` assignment, ready for the training loss (§1.4).

* :func:`gt_point_matches_homography`, :func:`gt_line_matches_homography` (§2.1, §2.2)
* :func:`gt_point_matches_depth`, :func:`gt_line_matches_depth` (§2.3)
"""

from ._common import IGNORE, UNMATCHED
from .depth import gt_line_matches_depth, gt_point_matches_depth, project_with_depth, sample_depth
from .homography import gt_line_matches_homography, gt_point_matches_homography

__all__ = [
    "UNMATCHED",
    "IGNORE",
    "gt_point_matches_homography",
    "gt_line_matches_homography",
    "gt_point_matches_depth",
    "gt_line_matches_depth",
    "sample_depth",
    "project_with_depth",
]
