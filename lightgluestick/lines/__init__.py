"""Line segments and wireframes (layer: lines).

* :func:`detect_lines` / :class:`LineDetector`: LSD through OpenCV (default) or pytlsd (optional),
  with the official ranking rule; :func:`lines_from_segments` for user-given segments.
* :func:`merge_endpoints` / :class:`Junctions`, :func:`assemble_wireframe`, :func:`build_wireframe`:
  the official wireframe construction (junctions first, then the kept keypoints).
"""

from .lsd import OPENCV_PRESETS, LineDetector, detect_lines, lines_from_segments
from .wireframe import Junctions, assemble_wireframe, build_wireframe, merge_endpoints, single_linkage_labels

__all__ = [
    "LineDetector",
    "detect_lines",
    "lines_from_segments",
    "OPENCV_PRESETS",
    "Junctions",
    "merge_endpoints",
    "assemble_wireframe",
    "build_wireframe",
    "single_linkage_labels",
]
