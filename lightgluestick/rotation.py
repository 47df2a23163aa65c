"""Quarter turns of an image and of coordinates, and the rotation search's choice rule.

The extractors and the matcher are not rotation invariant: :meth:`lightgluestick.Pipeline.match` with
``rotations=`` also matches image 1 after exact quarter turns (``np.rot90``) and keeps the best, its result
in image 1's pixels as given. A turn is counter-clockwise, in degrees, one of 0, 90, 180, 270 (``np.rot90(image,
angle // 90)``); with the top-left pixel centre at (0, 0) one turn moves ``(x, y)`` to ``(y, W - 1 - x)``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import torch

#: every quarter turn, the value of ``rotations="all"``
ALL_ROTATIONS: tuple[int, ...] = (0, 90, 180, 270)

#: the rules :func:`turn_score` knows (docs/results.md, "Rotation search", compares them)
RULES = ("matches", "confidence", "homography", "fundamental")

#: the shipped choice rule: the sum of the point and line match confidences
DEFAULT_RULE = "confidence"

#: first stage of the search: every turn is matched at this longer side (px) ...
SEARCH_SIDE = 512
#: ... with at most this many keypoints (the strongest; junctions are all kept)
SEARCH_KEYPOINTS = 256

Array = np.ndarray | torch.Tensor


def check_rotations(rotations: Any) -> tuple[int, ...]:
    """``rotations`` (ints, degrees counter-clockwise, or ``"all"``) as a tuple in the given order; a
    ValueError unless they are distinct multiples of 90 in [0, 360), at least one (no float, bool, 45, -90)."""
    if isinstance(rotations, str):
        if rotations.strip().lower() == "all":
            return ALL_ROTATIONS
        raise ValueError(f"rotations must be a list of quarter turns in degrees (0, 90, 180, 270) or 'all', got {rotations!r}")
    try:
        values = list(rotations)
    except TypeError:
        raise ValueError(f"rotations must be a list of quarter turns in degrees, got {rotations!r}") from None
    if not values:
        raise ValueError("rotations is empty: give at least one of 0, 90, 180, 270")
    for v in values:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"rotations must be ints (degrees), got {v!r} ({type(v).__name__})")
        if v % 90 != 0 or not 0 <= v < 360:
            raise ValueError(f"rotation {v} is not a quarter turn: use 0, 90, 180 or 270 (degrees, counter-clockwise)")
    if len(set(int(v) for v in values)) != len(values):
        raise ValueError(f"rotations {[int(v) for v in values]} repeat an angle")
    return tuple(int(v) for v in values)


def parse_rotations(text: str) -> tuple[int, ...]:
    """``"0,90,180,270"`` or ``"all"`` (the command-line form) -> :func:`check_rotations` of it."""
    if text.strip().lower() == "all":
        return ALL_ROTATIONS
    values = []
    for p in (p.strip() for p in text.split(",")):
        try:
            values.append(int(p))
        except ValueError:
            raise ValueError(f"rotations: {p!r} is not an integer angle (use e.g. 0,90,180,270 or all)") from None
    return check_rotations(values)


def turned_size(size: tuple[int, int], angle: int) -> tuple[int, int]:
    """``(W, H)`` of an image of ``size (W, H)`` after a turn by ``angle`` degrees."""
    w, h = size
    return (h, w) if (angle // 90) % 2 else (w, h)


def turn_image(image: Any, angle: int) -> Any:
    """The image turned counter-clockwise by ``angle`` degrees, exactly: ``np.rot90`` of an ``[H, W(, C)]``
    array, ``torch.rot90`` over the last two axes of a ``[..., H, W]`` tensor."""
    k = (angle // 90) % 4
    if isinstance(image, torch.Tensor):
        return torch.rot90(image, k, dims=(-2, -1)) if k else image
    return np.ascontiguousarray(np.rot90(image, k)) if k else image


def turn_points(xy: Array, angle: int, size: tuple[int, int]) -> Array:
    """Points ``[..., 2]`` (x, y) of an image of ``size (W, H)`` in that image turned counter-clockwise by
    ``angle`` degrees (exact; one turn: ``(x, y) -> (y, W - 1 - x)``), as the type given (numpy or torch)."""
    k = (angle // 90) % 4
    w, h = size
    stack = torch.stack if isinstance(xy, torch.Tensor) else np.stack
    out = xy
    for _ in range(k):
        out = stack([out[..., 1], (w - 1) - out[..., 0]], -1)
        w, h = h, w
    return out


def unturn_points(xy: Array, angle: int, size: tuple[int, int]) -> Array:
    """Inverse of :func:`turn_points` (``size (W, H)``: the image's **as given**)."""
    k = (angle // 90) % 4
    return turn_points(xy, (4 - k) % 4 * 90, turned_size(size, angle))


def turn_score(rule: str, points0: np.ndarray, points1: np.ndarray, point_scores: np.ndarray,
               line_scores: np.ndarray, lines0: np.ndarray | None = None, lines1: np.ndarray | None = None,
               threshold: float = 3.0) -> float:
    """The figure one turn of the search is ranked by (higher is better).

    Args:
        rule: ``"matches"`` (point + line matches), ``"confidence"`` (sum of the point and line match
            confidences), ``"homography"`` (point + line inliers of a RANSAC homography,
            :func:`lightgluestick.geometry.estimate_homography`) or ``"fundamental"`` (point inliers of
            ``cv2.findFundamentalMat``, RANSAC).
        points0, points1: ``[K, 2]`` matched point coordinates; ``point_scores`` ``[K]``.
        line_scores: ``[M]`` confidences of the line matches; ``lines0`` / ``lines1`` ``[M, 2, 2]`` their
            segments (needed by ``"homography"`` only).
        threshold: RANSAC inlier threshold in px.
    """
    if rule == "matches":
        return float(len(point_scores) + len(line_scores))
    if rule == "confidence":
        return float(np.sum(point_scores, dtype=np.float64) + np.sum(line_scores, dtype=np.float64))
    if rule == "homography":
        from .geometry import estimate_homography

        if len(points0) + len(line_scores) < 4:
            return 0.0
        _, info = estimate_homography(points0 if len(points0) else None, points1 if len(points0) else None,
                                      lines0 if len(line_scores) else None, lines1 if len(line_scores) else None,
                                      threshold=threshold, seed=0, max_iters=2000)
        return float(sum(int(np.asarray(info[key], bool).sum()) for key in ("point_inliers", "line_inliers")
                         if info.get(key) is not None))
    if rule == "fundamental":
        import cv2

        if len(points0) < 8:
            return 0.0
        _, mask = cv2.findFundamentalMat(np.asarray(points0, np.float64), np.asarray(points1, np.float64),
                                         cv2.FM_RANSAC, threshold, 0.999, 2000)
        return 0.0 if mask is None else float(mask.sum())
    raise ValueError(f"unknown rotation rule {rule!r}; choose one of {RULES}")


def choose(scores: Iterable[tuple[int, float]]) -> int:
    """The angle of the best ``(angle, score)``; a tie goes to the first (so to 0 when 0 is listed first)."""
    best, best_score = None, -np.inf
    for angle, s in scores:
        if s > best_score:
            best, best_score = angle, s
    return int(best)


def ordered(rotations: Sequence[int]) -> tuple[int, ...]:
    """The turns with 0 (no turn) first when listed, so that a tie keeps the image as given."""
    return tuple(sorted(rotations, key=lambda a: a != 0))


__all__ = ["ALL_ROTATIONS", "RULES", "DEFAULT_RULE", "SEARCH_SIDE", "SEARCH_KEYPOINTS", "check_rotations",
           "parse_rotations", "turned_size", "turn_image", "turn_points", "unturn_points", "turn_score", "choose",
           "ordered"]
