"""Ground-truth point and line matches between two views related by a homography.

Reference: GF ``geometry/gt_generation.py`` (``docs/reference.md`` §2.1, §2.2).
Coordinates follow :mod:`lightgluestick.types` (x, y pixels, centre of the top-left pixel at
(0, 0)); ``H_0to1`` maps image-0 pixels to image-1 pixels in the same convention.

Differences from the reference, all on purpose:

* the warp divides by the exact homogeneous coordinate (GF: ``w + 1e-5``);
* the segment length of the line overlap test is kept in the working dtype (GF: float16);
* padded nodes / lines (``mask*`` / ``valid*`` False) are excluded from every nearest-neighbour
  and overlap computation and labelled :data:`IGNORE` (GF computes the GT on its random padding);
* empty inputs return the labels as a dict like any other input (GF returns a tuple).
"""

from __future__ import annotations

import torch

from ._common import (
    IGNORE,
    UNMATCHED,
    SizeLike,
    check_batch,
    check_finite_where,
    check_mask,
    check_matrix_batch,
    check_tensor,
    check_thresholds,
    clip_lines,
    close_counts,
    hungarian_line_labels,
    image_sizes,
    invert,
    outside,
    point_labels,
    sample_lines,
    sq_dist,
    warp,
)

__all__ = ["UNMATCHED", "IGNORE", "gt_point_matches_homography", "gt_line_matches_homography"]


def work_dtype(*tensors: torch.Tensor) -> torch.dtype:
    """The promoted dtype of the inputs, at least float32 (squared pixel distances overflow
    float16 / bfloat16 is too coarse), so AMP-cast inputs still get exact labels."""
    dtype = torch.float32
    for t in tensors:
        dtype = torch.promote_types(dtype, t.dtype)
    return dtype


@torch.no_grad()
def gt_point_matches_homography(
    kp0: torch.Tensor,
    kp1: torch.Tensor,
    H_0to1: torch.Tensor,
    pos_th: float = 3.0,
    neg_th: float = 5.0,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Point labels from a homography (§2.1).

    With ``p0->1 = H p0`` and ``p1->0 = H^-1 p1``: ``dist0[i, j] = |p0->1_i - p1_j|²``,
    ``dist1[i, j] = |p0_i - p1->0_j|²`` and ``dist = max(dist0, dist1)``. A pair is positive when
    it is a mutual nearest neighbour on ``dist`` and ``dist < pos_th²``; a node of image 0 is
    unmatched when ``min_j dist0 > neg_th²`` (image 1: ``min_i dist1 > neg_th²``); every other
    node is ignored (e.g. a point 2 px away whose neighbour prefers another point, or 4 px away).

    Args:
        kp0: ``[B, N, 2]`` keypoints of image 0 (x, y px).
        kp1: ``[B, M, 2]`` keypoints of image 1.
        H_0to1: ``[B, 3, 3]`` (or ``[3, 3]``, shared) homography from image 0 to image 1.
        pos_th: positive threshold in px (GF configs: 3).
        neg_th: unmatched threshold in px (GF configs: 5); ``pos_th <= neg_th``.
        mask0: optional ``[B, N]`` bool, False for padded nodes (labelled IGNORE, never matched,
            never anyone's nearest neighbour). ``mask1`` likewise ``[B, M]``.

    Returns:
        ``matches0`` ``[B, N]`` int64, ``matches1`` ``[B, M]`` int64 (index, -1 UNMATCHED,
        -2 IGNORE), ``assignment`` ``[B, N, M]`` bool (the positives), ``proj_0to1`` ``[B, N, 2]``
        and ``proj_1to0`` ``[B, M, 2]`` (the warped keypoints; ``inf`` where sent to infinity).
    """
    check_tensor(kp0, "kp0", (2,), 3)
    check_tensor(kp1, "kp1", (2,), 3)
    B = check_batch([("kp0", kp0), ("kp1", kp1)])
    check_thresholds(pos_th=pos_th, neg_th=neg_th)
    if pos_th > neg_th:
        raise ValueError(f"pos_th ({pos_th}) must not exceed neg_th ({neg_th})")
    H = check_matrix_batch(H_0to1, "H_0to1", 3, B).to(kp0.device)
    dtype = work_dtype(kp0, kp1, H)
    N, M = kp0.shape[1], kp1.shape[1]
    mask0 = check_mask(mask0, "mask0", (B, N), kp0.device)
    mask1 = check_mask(mask1, "mask1", (B, M), kp0.device)
    p0 = check_finite_where(kp0.to(dtype), mask0, "kp0")
    p1 = check_finite_where(kp1.to(dtype), mask1, "kp1")
    H = H.to(dtype)
    H_inv = invert(H, "H_0to1")

    p0_1 = warp(p0, H)
    p1_0 = warp(p1, H_inv)
    dist0 = sq_dist(p0_1, p1)
    dist1 = sq_dist(p0, p1_0)
    dist = torch.maximum(dist0, dist1)
    m0, m1, assignment = point_labels(
        dist0, dist1, dist, pos_th, neg_th, mask0, mask1, mask0, mask1
    )
    return {
        "matches0": m0,
        "matches1": m1,
        "assignment": assignment,
        "proj_0to1": p0_1,
        "proj_1to0": p1_0,
    }


def check_lines(lines, name: str) -> torch.Tensor:
    if not isinstance(lines, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(lines).__name__}")
    if lines.dim() != 4 or tuple(lines.shape[2:]) != (2, 2):
        raise ValueError(f"{name} must have shape [B, L, 2, 2], got {list(lines.shape)}")
    if not lines.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {lines.dtype}")
    return lines


def check_line_params(n_samples: int, perp_th: float, overlap_th: float, min_visibility: float) -> None:
    if not isinstance(n_samples, int) or isinstance(n_samples, bool) or n_samples < 2:
        raise ValueError(f"n_samples must be an int >= 2, got {n_samples!r}")
    check_thresholds(perp_th=perp_th)
    for k, v in (("overlap_th", overlap_th), ("min_visibility", min_visibility)):
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not (0.0 <= v <= 1.0):
            raise ValueError(f"{k} must be a number in [0, 1], got {v!r}")


@torch.no_grad()
def gt_line_matches_homography(
    lines0: torch.Tensor,
    lines1: torch.Tensor,
    H_0to1: torch.Tensor,
    image_size0: SizeLike,
    image_size1: SizeLike,
    n_samples: int = 50,
    perp_th: float = 5.0,
    overlap_th: float = 0.2,
    min_visibility: float = 0.5,
    valid0: torch.Tensor | None = None,
    valid1: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Line-segment labels from a homography (§2.2).

    1. Segments are clipped to ``[0, W-1] x [0, H-1]`` of their own image.
    2. ``n_samples`` points per segment, endpoints included, are warped to the other image.
    3. A line is out of view when the fraction of its warped samples outside the other image
       (``x < 0``, ``y < 0``, ``x >= W``, ``y >= H``) is ``>= 1 - min_visibility``.
    4. ``close0[i, j]`` = samples of warped line ``j`` (image 1 -> 0) closer than ``perp_th`` to
       segment ``i`` and projecting inside it; ``close1[j, i]`` the same the other way.
    5. Candidates: ``close0 > n·overlap_th`` and ``close1ᵀ > n·overlap_th`` and neither line out
       of view. A line without candidate, or out of view, is UNMATCHED; padded lines are IGNORE.
    6. One-to-one Hungarian assignment (``scipy.optimize.linear_sum_assignment``) on the cost
       ``-close0·close1ᵀ``, with unmatched / ignored rows and columns set to 1e6; assigned
       candidate pairs are the positives.

    Args:
        lines0: ``[B, L0, 2, 2]`` segments of image 0, ``lines0[b, l, e]`` = (x, y) of endpoint e.
        lines1: ``[B, L1, 2, 2]`` segments of image 1.
        H_0to1: ``[B, 3, 3]`` (or ``[3, 3]``) homography image 0 -> image 1.
        image_size0, image_size1: ``(W, H)`` or ``[B, 2]`` tensors (per item).
        n_samples: samples per segment (GF: 50).
        perp_th: perpendicular distance threshold in px (GF: 5).
        overlap_th: minimum fraction of close samples, both ways (GF: 0.2, strict ``>``).
        min_visibility: minimum in-view fraction (GF homography matcher: 0.5).
        valid0, valid1: optional ``[B, L0]`` / ``[B, L1]`` bool, False for padded lines.

    Returns:
        ``line_matches0`` ``[B, L0]`` int64, ``line_matches1`` ``[B, L1]`` int64,
        ``line_assignment`` ``[B, L0, L1]`` bool.
    """
    check_lines(lines0, "lines0")
    check_lines(lines1, "lines1")
    B = check_batch([("lines0", lines0), ("lines1", lines1)])
    check_line_params(n_samples, perp_th, overlap_th, min_visibility)
    H = check_matrix_batch(H_0to1, "H_0to1", 3, B).to(lines0.device)
    dtype = work_dtype(lines0, lines1, H)
    L0, L1 = lines0.shape[1], lines1.shape[1]
    valid0 = check_mask(valid0, "valid0", (B, L0), lines0.device)
    valid1 = check_mask(valid1, "valid1", (B, L1), lines0.device)
    l0 = check_finite_where(lines0.to(dtype), valid0, "lines0")
    l1 = check_finite_where(lines1.to(dtype), valid1, "lines1")
    H = H.to(dtype)
    H_inv = invert(H, "H_0to1")
    size0 = image_sizes(image_size0, "image_size0", B, l0)
    size1 = image_sizes(image_size1, "image_size1", B, l0)

    l0 = clip_lines(l0, size0)
    l1 = clip_lines(l1, size1)
    pts0_1 = warp(sample_lines(l0, n_samples), H)  # [B, L0, n, 2] in image 1
    pts1_0 = warp(sample_lines(l1, n_samples), H_inv)  # [B, L1, n, 2] in image 0

    out_of1 = outside(pts0_1, size1).to(dtype).mean(-1) >= (1 - min_visibility)  # [B, L0]
    out_of0 = outside(pts1_0, size0).to(dtype).mean(-1) >= (1 - min_visibility)  # [B, L1]

    close0 = close_counts(l0, pts1_0, perp_th)  # [B, L0, L1]
    close1_t = close_counts(l1, pts0_1, perp_th).transpose(1, 2)  # [B, L0, L1]
    min_close = n_samples * overlap_th
    mask_close = (
        (close1_t > min_close)
        & (close0 > min_close)
        & ~out_of0[:, None, :]
        & ~out_of1[:, :, None]
        & valid0[:, :, None]
        & valid1[:, None, :]
    )
    unmatched0 = ~mask_close.any(2) | out_of1
    unmatched1 = ~mask_close.any(1) | out_of0
    m0, m1, positive = hungarian_line_labels(
        close0, close1_t, mask_close, unmatched0, unmatched1, ~valid0, ~valid1
    )
    return {"line_matches0": m0, "line_matches1": m1, "line_assignment": positive}
