"""Ground-truth point and line matches from depth maps, intrinsics and a relative pose.

Reference: GF ``geometry/gt_generation.py`` and ``geometry/depth.py``
(``docs/reference.md`` §2.3). Conventions (:mod:`lightgluestick.types`): pixel
coordinates (x, y) with the centre of the top-left pixel at (0, 0); ``depth[b, r, c]`` is the
z-depth at pixel centre ``(x, y) = (c, r)``; ``K`` maps camera coordinates to those pixels;
``T_0to1`` maps camera-0 coordinates to camera-1 coordinates (``X1 = R X0 + t``).

Differences from the reference, all on purpose:

* pixel-centre convention: GF samples depth with ``grid_sample(align_corners=False)`` on
  ``p / (w, h)`` (pixel corners at integers); we sample at pixel centres, with border padding
  for points within half a pixel of the border (GF blends in zeros there);
* a projection is in view when ``z > 1e-4`` and ``0 <= x <= W-1``, ``0 <= y <= H-1`` with ``(W, H)``
  the other view's ``image_size`` (default: its depth map size), not GF's camera size
  ``(2 c_x, 2 c_y)``;
* points behind the other camera project to ``inf`` (GF clamps ``z`` and projects anyway);
* ``T_1to0`` is always ``T_0to1^-1`` (GF's lookup bug makes it so too, §2.3);
* padded nodes / lines are excluded and IGNORE, as in :mod:`lightgluestick_lab.gt.homography`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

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
)
from .homography import check_line_params, check_lines, work_dtype

__all__ = [
    "UNMATCHED",
    "IGNORE",
    "sample_depth",
    "project_with_depth",
    "gt_point_matches_depth",
    "gt_line_matches_depth",
]

_Z_EPS = 1e-4  # GF Camera projection: valid z > 1e-4


def _check_depth(depth, name: str, batch: int) -> torch.Tensor:
    check_tensor(depth, name, (), 3)
    if depth.shape[0] != batch:
        raise ValueError(f"batch size mismatch: {name} has {depth.shape[0]}, the points have {batch}")
    if depth.shape[1] < 1 or depth.shape[2] < 1:
        raise ValueError(f"{name} must be non-empty [B, H, W], got {list(depth.shape)}")
    if not bool(torch.isfinite(depth).all()):
        raise ValueError(f"{name} contains NaN or inf (mark missing depth with 0)")
    return depth


def sample_depth(points: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth at ``points`` ``[B, N, 2]`` from ``depth`` ``[B, H, W]`` (0 or negative = missing).

    Bilinear interpolation of the four pixel centres around each point; where one of them is
    missing, the nearest pixel (GF ``sample_depth``: NaN bilinear → nearest). Points further
    than half a pixel outside the pixel grid, or without a positive depth, are invalid.

    Returns ``(d [B, N], valid [B, N] bool)`` with ``d = 0`` where invalid.
    """
    B, Hh, Ww = depth.shape
    dm = torch.where(depth > 0, depth, torch.full_like(depth, float("nan")))[:, None]  # [B,1,H,W]
    pts = points.to(depth.dtype)
    # pixel centres 0..W-1 ↔ -1..1 with align_corners=True
    gx = pts[..., 0] * (2.0 / max(Ww - 1, 1)) - 1.0 if Ww > 1 else torch.zeros_like(pts[..., 0])
    gy = pts[..., 1] * (2.0 / max(Hh - 1, 1)) - 1.0 if Hh > 1 else torch.zeros_like(pts[..., 1])
    grid = torch.stack([gx, gy], -1)[:, None]  # [B, 1, N, 2]
    lin = F.grid_sample(dm, grid, mode="bilinear", padding_mode="border", align_corners=True)
    near = F.grid_sample(dm, grid, mode="nearest", padding_mode="border", align_corners=True)
    d = torch.where(torch.isnan(lin), near, lin)[:, 0, 0]  # [B, N]
    inside = (
        (pts[..., 0] >= -0.5) & (pts[..., 0] <= Ww - 0.5) & (pts[..., 1] >= -0.5) & (pts[..., 1] <= Hh - 0.5)
    )
    valid = inside & ~torch.isnan(d) & (d > 0)
    d = torch.where(valid, d, torch.zeros_like(d))
    return d, valid


def project_with_depth(
    points: torch.Tensor,
    d: torch.Tensor,
    K_i: torch.Tensor,
    K_j: torch.Tensor,
    T_itoj: torch.Tensor,
    size_j: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Lift ``points`` ``[B, N, 2]`` of view i with depth ``d`` ``[B, N]``, move them with
    ``T_itoj`` ``[B, 4, 4]`` and project with ``K_j``. Returns ``(p_j [B, N, 2], in_view [B, N])``;
    points behind camera j (``z <= 1e-4``) come out as ``inf``."""
    ones = torch.ones_like(points[..., :1])
    rays = torch.cat([points, ones], -1) @ torch.linalg.inv(K_i).transpose(1, 2)  # [B, N, 3]
    X = rays * d[..., None]
    Xj = X @ T_itoj[:, :3, :3].transpose(1, 2) + T_itoj[:, None, :3, 3]
    z = Xj[..., 2]
    front = z > _Z_EPS
    zc = torch.where(front, z, torch.ones_like(z))
    uvw = Xj @ K_j.transpose(1, 2)
    p = uvw[..., :2] / zc[..., None]
    p = torch.where(front[..., None], p, torch.full_like(p, float("inf")))
    s = size_j[:, None, :]
    in_view = front & ((p >= 0) & (p <= s - 1)).all(-1)
    return p, in_view


def _setup(name0, x0, name1, x1, depth0, depth1, K0, K1, T_0to1, image_size0, image_size1):
    B = check_batch([(name0, x0), (name1, x1)])
    dev = x0.device
    depth0 = _check_depth(depth0, "depth0", B).to(dev)
    depth1 = _check_depth(depth1, "depth1", B).to(dev)
    K0 = check_matrix_batch(K0, "K0", 3, B).to(dev)
    K1 = check_matrix_batch(K1, "K1", 3, B).to(dev)
    T = check_matrix_batch(T_0to1, "T_0to1", 4, B).to(dev)
    dtype = work_dtype(x0, x1, depth0, depth1, K0, K1, T)
    K0, K1, T = K0.to(dtype), K1.to(dtype), T.to(dtype)
    invert(K0, "K0")
    invert(K1, "K1")
    T_inv = invert(T, "T_0to1")
    depth0, depth1 = depth0.to(dtype), depth1.to(dtype)
    ref = depth0
    if image_size0 is None:
        image_size0 = (depth0.shape[2], depth0.shape[1])
    if image_size1 is None:
        image_size1 = (depth1.shape[2], depth1.shape[1])
    size0 = image_sizes(image_size0, "image_size0", B, ref)
    size1 = image_sizes(image_size1, "image_size1", B, ref)
    return B, dtype, depth0, depth1, K0, K1, T, T_inv, size0, size1


@torch.no_grad()
def gt_point_matches_depth(
    kp0: torch.Tensor,
    kp1: torch.Tensor,
    depth0: torch.Tensor,
    depth1: torch.Tensor,
    K0: torch.Tensor,
    K1: torch.Tensor,
    T_0to1: torch.Tensor,
    pos_th: float = 3.0,
    neg_th: float = 5.0,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    image_size0: SizeLike | None = None,
    image_size1: SizeLike | None = None,
) -> dict[str, torch.Tensor]:
    """Point labels from depth and pose (§2.3).

    Each keypoint is lifted with its sampled depth and reprojected into the other view. A node
    is *visible* when its depth is valid and its projection is in view. ``dist`` = max of the
    squared forward / backward reprojection distances, ``inf`` unless both nodes are visible;
    positives = mutual nearest neighbours with ``dist < pos_th²``. A node with valid depth whose
    projection is farther than ``neg_th`` from every node of the other image is UNMATCHED;
    everything else (no depth, in between) is IGNORE.

    Args:
        kp0, kp1: ``[B, N, 2]``, ``[B, M, 2]`` keypoints (x, y px).
        depth0, depth1: ``[B, H, W]`` depth maps (z, 0 = missing).
        K0, K1: ``[B, 3, 3]`` (or ``[3, 3]``) intrinsics.
        T_0to1: ``[B, 4, 4]`` (or ``[4, 4]``) camera 0 -> camera 1.
        pos_th, neg_th: thresholds in px (3 and 5 in the GF configs).
        mask0, mask1: optional bool ``[B, N]`` / ``[B, M]``, False for padded nodes.
        image_size0, image_size1: ``(W, H)`` or ``[B, 2]``; default the depth map sizes.

    Returns:
        ``matches0`` ``[B, N]``, ``matches1`` ``[B, M]`` (int64), ``assignment`` ``[B, N, M]``,
        ``proj_0to1``, ``proj_1to0``, ``visible0`` ``[B, N]``, ``visible1`` ``[B, M]``,
        ``valid_depth0``, ``valid_depth1``.
    """
    check_tensor(kp0, "kp0", (2,), 3)
    check_tensor(kp1, "kp1", (2,), 3)
    check_thresholds(pos_th=pos_th, neg_th=neg_th)
    if pos_th > neg_th:
        raise ValueError(f"pos_th ({pos_th}) must not exceed neg_th ({neg_th})")
    B, dtype, depth0, depth1, K0, K1, T, T_inv, size0, size1 = _setup(
        "kp0", kp0, "kp1", kp1, depth0, depth1, K0, K1, T_0to1, image_size0, image_size1
    )
    N, M = kp0.shape[1], kp1.shape[1]
    mask0 = check_mask(mask0, "mask0", (B, N), kp0.device)
    mask1 = check_mask(mask1, "mask1", (B, M), kp0.device)
    p0 = check_finite_where(kp0.to(dtype), mask0, "kp0")
    p1 = check_finite_where(kp1.to(dtype), mask1, "kp1")

    d0, vd0 = sample_depth(p0, depth0)
    d1, vd1 = sample_depth(p1, depth1)
    vd0 &= mask0
    vd1 &= mask1
    p0_1, view0 = project_with_depth(p0, d0, K0, K1, T, size1)
    p1_0, view1 = project_with_depth(p1, d1, K1, K0, T_inv, size0)
    vis0, vis1 = vd0 & view0, vd1 & view1

    dist0 = sq_dist(p0_1, p1)
    dist1 = sq_dist(p0, p1_0)
    dist = torch.maximum(dist0, dist1)
    inf = torch.full((), float("inf"), dtype=dist.dtype, device=dist.device)
    dist = torch.where(vis0[:, :, None] & vis1[:, None, :], dist, inf)
    # the one-directional distances need only the projected side's depth
    dist0 = torch.where(vd0[:, :, None], dist0, inf)
    dist1 = torch.where(vd1[:, None, :], dist1, inf)
    m0, m1, assignment = point_labels(dist0, dist1, dist, pos_th, neg_th, vd0, vd1, mask0, mask1)
    return {
        "matches0": m0,
        "matches1": m1,
        "assignment": assignment,
        "proj_0to1": p0_1,
        "proj_1to0": p1_0,
        "visible0": vis0,
        "visible1": vis1,
        "valid_depth0": vd0,
        "valid_depth1": vd1,
    }


@torch.no_grad()
def gt_line_matches_depth(
    lines0: torch.Tensor,
    lines1: torch.Tensor,
    depth0: torch.Tensor,
    depth1: torch.Tensor,
    K0: torch.Tensor,
    K1: torch.Tensor,
    T_0to1: torch.Tensor,
    n_samples: int = 50,
    perp_th: float = 5.0,
    overlap_th: float = 0.2,
    min_visibility: float = 0.5,
    valid0: torch.Tensor | None = None,
    valid1: torch.Tensor | None = None,
    image_size0: SizeLike | None = None,
    image_size1: SizeLike | None = None,
) -> dict[str, torch.Tensor]:
    """Line-segment labels from depth and pose (§2.3, lines).

    As :func:`lightgluestick_lab.gt.gt_line_matches_homography`, with these rules:

    * segments are clipped to their own depth map; ``n_samples`` points each are lifted with
      the sampled depth and projected into the other view;
    * a sample counts in the overlap only if it is *visible* (valid depth, in view);
    * candidates need more than ``overlap_th`` of the **visible** samples of each line close to
      the other segment (both ways);
    * UNMATCHED: no candidate, or out of view (the fraction of samples projected outside the
      other image is ``>= 1 - min_visibility``; samples without depth count as inside, as in GF);
    * IGNORE: padded lines, and lines whose fraction of valid-depth samples is
      ``< min_visibility``.

    Args:
        lines0, lines1: ``[B, L0, 2, 2]``, ``[B, L1, 2, 2]`` segments (x, y px).
        depth0, depth1, K0, K1, T_0to1: as in :func:`gt_point_matches_depth`.
        n_samples, perp_th, overlap_th, min_visibility: GF 50, 5 px, 0.2, 0.5.
        valid0, valid1: optional bool ``[B, L0]`` / ``[B, L1]``, False for padded lines.
        image_size0, image_size1: ``(W, H)`` or ``[B, 2]``; default the depth map sizes.

    Returns:
        ``line_matches0`` ``[B, L0]``, ``line_matches1`` ``[B, L1]`` (int64),
        ``line_assignment`` ``[B, L0, L1]`` bool.
    """
    check_lines(lines0, "lines0")
    check_lines(lines1, "lines1")
    check_line_params(n_samples, perp_th, overlap_th, min_visibility)
    B, dtype, depth0, depth1, K0, K1, T, T_inv, size0, size1 = _setup(
        "lines0", lines0, "lines1", lines1, depth0, depth1, K0, K1, T_0to1, image_size0, image_size1
    )
    L0, L1 = lines0.shape[1], lines1.shape[1]
    dev = lines0.device
    valid0 = check_mask(valid0, "valid0", (B, L0), dev)
    valid1 = check_mask(valid1, "valid1", (B, L1), dev)
    l0 = check_finite_where(lines0.to(dtype), valid0, "lines0")
    l1 = check_finite_where(lines1.to(dtype), valid1, "lines1")
    dsize0 = torch.tensor([depth0.shape[2], depth0.shape[1]], dtype=dtype, device=dev)[None].expand(B, 2)
    dsize1 = torch.tensor([depth1.shape[2], depth1.shape[1]], dtype=dtype, device=dev)[None].expand(B, 2)
    l0 = clip_lines(l0, dsize0)
    l1 = clip_lines(l1, dsize1)
    n = n_samples
    s0 = sample_lines(l0, n).reshape(B, L0 * n, 2)
    s1 = sample_lines(l1, n).reshape(B, L1 * n, 2)
    d0, vd0 = sample_depth(s0, depth0)
    d1, vd1 = sample_depth(s1, depth1)
    s0_1, view0 = project_with_depth(s0, d0, K0, K1, T, size1)
    s1_0, view1 = project_with_depth(s1, d1, K1, K0, T_inv, size0)
    vis0 = (vd0 & view0).reshape(B, L0, n)
    vis1 = (vd1 & view1).reshape(B, L1, n)
    vd0 = vd0.reshape(B, L0, n)
    vd1 = vd1.reshape(B, L1, n)
    s0_1 = s0_1.reshape(B, L0, n, 2)
    s1_0 = s1_0.reshape(B, L1, n, 2)

    # out of view: samples without depth count as inside (GF projects them to NaN)
    out_of1 = (outside(s0_1, size1) & vd0).to(dtype).mean(-1) >= (1 - min_visibility)  # [B, L0]
    out_of0 = (outside(s1_0, size0) & vd1).to(dtype).mean(-1) >= (1 - min_visibility)  # [B, L1]

    close0 = close_counts(l0, s1_0, perp_th, vis1)  # [B, L0, L1]
    close1_t = close_counts(l1, s0_1, perp_th, vis0).transpose(1, 2)  # [B, L0, L1]
    nvis0 = vis0.to(dtype).sum(-1)  # [B, L0]
    nvis1 = vis1.to(dtype).sum(-1)  # [B, L1]
    mask_close = (
        (close1_t > nvis0[:, :, None] * overlap_th)
        & (close0 > nvis1[:, None, :] * overlap_th)
        & valid0[:, :, None]
        & valid1[:, None, :]
    )
    unmatched0 = ~mask_close.any(2) | out_of1
    unmatched1 = ~mask_close.any(1) | out_of0
    ignore0 = (vd0.to(dtype).mean(-1) < min_visibility) | ~valid0
    ignore1 = (vd1.to(dtype).mean(-1) < min_visibility) | ~valid1
    m0, m1, positive = hungarian_line_labels(
        close0, close1_t, mask_close, unmatched0, unmatched1, ignore0, ignore1
    )
    return {"line_matches0": m0, "line_matches1": m1, "line_assignment": positive}
