"""Homography -> relative pose, and relative pose errors (numpy / OpenCV).

Camera convention: a 3-D point ``X0`` in camera-0 coordinates is ``X1 = R X0 + t`` in camera 1; pixels
``x ~ K X``. A plane ``n^T X0 = d`` (``d > 0``, ``n`` unit, pointing from camera 0 towards the plane)
induces ``H ~ K1 (R + t n^T / d) K0^-1`` from image 0 to image 1, so ``t`` is known only up to scale.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from .homography import as_float64

__all__ = ["pose_from_homography", "relative_pose_error", "rotation_error", "translation_angle_error"]

Array = np.ndarray | torch.Tensor


def _mat3(x, name: str) -> np.ndarray:
    a = as_float64(x, name)
    if a.shape != (3, 3):
        raise ValueError(f"{name} must have shape [3, 3], got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _depths(R: np.ndarray, t: np.ndarray, m0: np.ndarray, m1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares depths ``(z0, z1)`` with ``z0 R m0 + t = z1 m1`` for rays ``m0, m1 [N, 3]``."""
    a = m0 @ R.T  # R m0
    b = -m1
    aa, ab, bb = (a * a).sum(1), (a * b).sum(1), (b * b).sum(1)
    ra, rb = -(a @ t), -(b @ t)
    det = aa * bb - ab * ab
    with np.errstate(divide="ignore", invalid="ignore"):
        z0 = (bb * ra - ab * rb) / det
        z1 = (aa * rb - ab * ra) / det
    return z0, z1


def pose_from_homography(H: Array, K0: Array, K1: Array, points0: Array, points1: Array,
                         ) -> tuple[np.ndarray, np.ndarray, dict]:
    """Relative pose from a plane-induced homography ``H`` ``[3, 3]`` (image 0 -> 1, pixels), intrinsics
    ``K0``, ``K1`` ``[3, 3]`` and ``[N >= 1, 2]`` inlier matches (pixels).

    ``cv2.decomposeHomographyMat`` of ``K1^-1 H K0`` gives up to 4 candidates ``(R, t / d, n)``, chosen
    deterministically by

    1. **cheirality**: the most matches triangulated in front of both cameras (``z0 > 0``, ``z1 > 0``) *and*
       on the plane in front of camera 0 (``n^T m0 > 0``), which removes the mirrored ``(R, -t, -n)``;
    2. **tie-break** among the rest (typically two, inseparable even without noise): the normal facing
       camera 0 most directly, largest ``|n . m_mean|`` (``m_mean`` the mean unit viewing ray; planes are
       more often seen front-on than at grazing angles); ``info["ambiguous"]`` says when this decided.

    Returns:
        ``(R [3, 3], t [3], info)`` numpy float64; ``t`` has unit norm. ``info``: ``normal`` (``n`` in
        camera 0), ``candidates`` (list of ``(R, t, n)``), ``num_in_front`` (per candidate), ``index``
        (chosen), ``ambiguous`` (the tie-break decided), ``num_solutions``.

    Raises:
        ValueError: bad shapes, non-finite or singular inputs.
    """
    Hm, K0m, K1m = _mat3(H, "H"), _mat3(K0, "K0"), _mat3(K1, "K1")
    p0, p1 = as_float64(points0, "points0"), as_float64(points1, "points1")
    if p0.ndim != 2 or p0.shape[1] != 2 or p0.shape != p1.shape or len(p0) == 0:
        raise ValueError(f"points0/points1 must both be [N >= 1, 2], got {p0.shape} and {p1.shape}")
    if not (np.isfinite(p0).all() and np.isfinite(p1).all()):
        raise ValueError("points0/points1 contain NaN or inf")
    for name, K in (("K0", K0m), ("K1", K1m), ("H", Hm)):
        if abs(np.linalg.det(K)) < 1e-12 * max(np.abs(K).max() ** 3, 1e-300):
            raise ValueError(f"{name} is singular")
    Hc = np.linalg.inv(K1m) @ Hm @ K0m
    n_sol, Rs, ts, ns = cv2.decomposeHomographyMat(Hc, np.eye(3))
    cands = [(np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3),
              np.asarray(n, np.float64).reshape(3)) for R, t, n in zip(Rs, ts, ns, strict=True)]
    m0 = np.concatenate([p0, np.ones((len(p0), 1))], 1) @ np.linalg.inv(K0m).T
    m1 = np.concatenate([p1, np.ones((len(p1), 1))], 1) @ np.linalg.inv(K1m).T
    mean_ray = (m0 / np.linalg.norm(m0, axis=1, keepdims=True)).mean(0)
    mean_ray /= np.linalg.norm(mean_ray)
    counts, facing = [], []
    for R, t, n in cands:  # at most 4 candidates
        z0, z1 = _depths(R, t, m0, m1)
        front = (z0 > 0) & (z1 > 0) & (m0 @ n > 0)
        counts.append(int(front.sum()))
        facing.append(abs(float(n @ mean_ray)))
    counts_a = np.array(counts)
    best = np.flatnonzero(counts_a == counts_a.max())
    idx = int(best[np.argmax(np.array(facing)[best])])
    R, t, n = cands[idx]
    tn = np.linalg.norm(t)
    t_unit = t / tn if tn > 0 else t
    info = {
        "normal": n,
        "candidates": cands,
        "num_in_front": counts,
        "index": idx,
        "ambiguous": len(best) > 1,
        "num_solutions": int(n_sol),
    }
    return R, t_unit, info


def translation_angle_error(t: Array, t_gt: Array) -> float | np.ndarray:
    """Angle between translation directions in degrees, folded to ``min(e, 180 - e)`` (sign-free, as in
    docs/reference.md §3.3). ``[..., 3]`` inputs; zero-length vectors give ``inf``."""
    a, b = as_float64(t, "t"), as_float64(t_gt, "t_gt")
    if a.shape[-1:] != (3,) or b.shape[-1:] != (3,):
        raise ValueError(f"t and t_gt must be [..., 3], got {a.shape} and {b.shape}")
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.clip((a * b).sum(-1) / (na * nb), -1.0, 1.0)
    e = np.degrees(np.arccos(c))
    e = np.minimum(e, 180.0 - e)
    e = np.where((na > 0) & (nb > 0) & np.isfinite(e), e, np.inf)
    return float(e) if e.ndim == 0 else e


def rotation_error(R: Array, R_gt: Array) -> float | np.ndarray:
    """Rotation angle of ``R^T R_gt`` in degrees: ``arccos(clip((tr - 1) / 2, -1, 1))`` (§3.3)."""
    a, b = as_float64(R, "R"), as_float64(R_gt, "R_gt")
    if a.shape[-2:] != (3, 3) or b.shape[-2:] != (3, 3):
        raise ValueError(f"R and R_gt must be [..., 3, 3], got {a.shape} and {b.shape}")
    tr = np.einsum("...ji,...ji->...", a, b)  # trace(R^T R_gt)
    e = np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
    e = np.where(np.isfinite(e), e, np.inf)
    return float(e) if e.ndim == 0 else e


def relative_pose_error(R: Array, t: Array, R_gt: Array, t_gt: Array
                        ) -> tuple[float | np.ndarray, float | np.ndarray]:
    """Relative pose error of docs/reference.md §3.3 (GF ``geometry/epipolar.py``, ``eval/utils.py``) of
    rotations ``[..., 3, 3]`` and translations ``[..., 3]`` (any scale): ``(t_err_deg, R_err_deg)``, floats
    or arrays; the pose AUC uses ``max(t_err, R_err)``."""
    return translation_angle_error(t, t_gt), rotation_error(R, R_gt)

