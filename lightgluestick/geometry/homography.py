"""Homography primitives (numpy / torch only).

Conventions: ``H`` maps image 0 to image 1, ``x1 ~ H @ [x0, y0, 1]``; coordinates are ``(x, y)`` pixels
with the centre of the top-left pixel at (0, 0) (see :mod:`lightgluestick.types`). Segments are
``[..., 2, 2]`` arrays, ``seg[..., e, :]`` = (x, y) of endpoint ``e``.

Public functions take numpy arrays or torch tensors; the result follows the inputs' type (torch: dtype
and device) unless stated otherwise.

The linear solver treats points and lines uniformly: every correspondence yields two *incidence
constraints* ``l^T H x0 = 0`` with ``x0`` a homogeneous point of image 0 and ``l`` a line of image 1
normalised to ``a^2 + b^2 = 1``:

* a point match ``x0 <-> (u, v)``: ``x0`` twice, with the lines ``x = u`` ``(1, 0, -u)`` and ``y = v``
  ``(0, 1, -v)`` (this is exactly the classic 2-row point DLT);
* a line match ``seg0 <-> seg1``: the two endpoints of ``seg0``, each with the line through ``seg1``.

Each constraint is the row ``kron(l, x0)`` of a ``[2K, 9]`` system ``A h = 0`` for ``h`` = row-major
``H``. Four correspondences give an 8 x 9 system whose null vector is ``H`` for 4 points, 3 points + 1
line, 1 point + 3 lines and 4 lines. **2 points + 2 lines are not minimal**: consistent data give only 7
independent rows (a 2-D null space), see :mod:`.ransac`; with 5 or more correspondences any mix works.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

Array = np.ndarray | torch.Tensor

__all__ = [
    "warp_points", "warp_lines", "hartley_normalization", "normalize_points", "line_through_segments",
    "incidence_rows", "solve_homography_dlt", "solve_minimal_batched", "homography_is_degenerate",
    "point_transfer_error", "line_transfer_error", "line_endpoint_error", "line_cofactor",
    "sym_transfer_error", "corner_error",
]


# --------------------------------------------------------------------------------------------- helpers
def _is_torch(x) -> bool:
    return isinstance(x, torch.Tensor)


def as_float64(x, name: str) -> np.ndarray:
    """numpy float64 copy-free view of ``x`` (numpy / torch / nested lists)."""
    if _is_torch(x):
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array or tensor, got {type(x).__name__}") from exc
    return arr


def _check_h(H, name: str = "H") -> None:
    if not (_is_torch(H) or isinstance(H, np.ndarray)):
        raise TypeError(f"{name} must be a numpy array or torch tensor, got {type(H).__name__}")
    if H.ndim < 2 or tuple(H.shape[-2:]) != (3, 3):
        raise ValueError(f"{name} must have shape [..., 3, 3], got {tuple(H.shape)}")


def _check_last(x, size: int, name: str) -> None:
    if not (_is_torch(x) or isinstance(x, np.ndarray)):
        raise TypeError(f"{name} must be a numpy array or torch tensor, got {type(x).__name__}")
    if x.ndim < 1 or x.shape[-1] != size:
        raise ValueError(f"{name} must have shape [..., {size}], got {tuple(x.shape)}")


# ------------------------------------------------------------------------------------------ warping
def warp_points(H: Array, points: Array) -> Array:
    """``[..., 2]`` ``points`` (x, y pixels) mapped by ``H`` ``[3, 3]`` or ``[*B, 3, 3]`` (then ``points``
    ``[*B, N, 2]``, broadcasting), same type as ``points`` (torch: dtype promoted with ``H``). Points mapped
    to the line at infinity come out as ``inf``/``nan`` (no silent clamping)."""
    _check_h(H)
    _check_last(points, 2, "points")
    if _is_torch(points) != _is_torch(H):
        raise TypeError("H and points must both be numpy arrays or both be torch tensors")
    if _is_torch(points):
        dtype = torch.promote_types(points.dtype, H.dtype)
        if not dtype.is_floating_point:
            dtype = torch.get_default_dtype()
        Ht = H.to(device=points.device, dtype=dtype)
        p = points.to(dtype)
        lin = Ht[..., :, :2].transpose(-1, -2)  # [*B, 2, 3]
        off = Ht[..., :, 2]
        if Ht.ndim > 2:
            off = off.unsqueeze(-2)
        q = p @ lin + off
        return q[..., :2] / q[..., 2:3]
    dtype = np.result_type(points.dtype, H.dtype, np.float32)
    Hn = H.astype(dtype, copy=False)
    lin = np.swapaxes(Hn[..., :, :2], -1, -2)
    off = Hn[..., :, 2]
    if Hn.ndim > 2:
        off = off[..., None, :]
    q = points.astype(dtype, copy=False) @ lin + off
    with np.errstate(divide="ignore", invalid="ignore"):
        return q[..., :2] / q[..., 2:3]


def warp_lines(H: Array, segments: Array) -> Array:
    """``[..., 2, 2]`` segments mapped by their endpoints (``H`` ``[3, 3]``, or ``[*B, 3, 3]`` with
    ``segments`` ``[*B, L, 2, 2]``)."""
    _check_h(H)
    _check_last(segments, 2, "segments")
    if segments.ndim < 2 or segments.shape[-2] != 2:
        raise ValueError(f"segments must have shape [..., 2, 2], got {tuple(segments.shape)}")
    shape = tuple(segments.shape)
    if H.ndim == 2:
        return warp_points(H, segments)
    # batched: flatten (L, 2) so warp_points sees [*B, 2L, 2]
    flat = segments.reshape(*shape[:-3], -1, 2)
    return warp_points(H, flat).reshape(shape)


# ------------------------------------------------------------------------------------ normalisation
def hartley_normalization(points: np.ndarray) -> np.ndarray:
    """Hartley's isotropic normalisation of ``points`` ``[N, 2]`` (numpy): ``T`` ``[3, 3]`` float64,
    ``x_n = s (x - c)``, centroid to the origin, mean distance to it ``sqrt(2)``; ``s = 1`` for a set with
    zero spread (or no points)."""
    pts = as_float64(points, "points")
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape [N, 2], got {pts.shape}")
    T = np.eye(3)
    if pts.shape[0] == 0:
        return T
    c = pts.mean(0)
    d = np.sqrt(((pts - c) ** 2).sum(1)).mean()
    s = np.sqrt(2.0) / d if d > 1e-12 and np.isfinite(d) else 1.0
    T[0, 0] = T[1, 1] = s
    T[:2, 2] = -s * c
    return T


def normalize_points(points: Array) -> tuple[Array, Array]:
    """``(points_n [N, 2], T [3, 3])``, ``points_n = T * points`` Hartley-normalised (type of ``points``)."""
    _check_last(points, 2, "points")
    T = hartley_normalization(as_float64(points, "points"))
    if _is_torch(points):
        Tt = torch.as_tensor(T, dtype=points.dtype if points.dtype.is_floating_point else None,
                             device=points.device)
        return warp_points(Tt, points), Tt
    out = points.astype(np.float64) * T[0, 0] + T[:2, 2]
    return out, T


def line_through_segments(segments: np.ndarray) -> np.ndarray:
    """``[..., 3]`` float64 ``(a, b, c)``, ``a x + b y + c = 0``, ``a^2 + b^2 = 1``, the line through each
    numpy segment ``[..., 2, 2]``; ``nan`` for zero-length segments (the line is undefined)."""
    seg = as_float64(segments, "segments")
    p = seg[..., 0, :]
    q = seg[..., 1, :]
    a = p[..., 1] - q[..., 1]
    b = q[..., 0] - p[..., 0]
    c = p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]
    n = np.sqrt(a * a + b * b)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([a, b, c], -1) / n[..., None]
    out[n <= 1e-12] = np.nan
    return out


def incidence_rows(points0: np.ndarray | None, points1: np.ndarray | None,
                   lines0: np.ndarray | None = None, lines1: np.ndarray | None = None) -> np.ndarray:
    """The two DLT rows (module docstring) of every point match ``[N, 2]`` and segment match
    ``[M, 2, 2]`` (each pair numpy or None): ``[N + M, 2, 9]`` float64, points first; ``nan`` rows for
    zero-length segments of image 1."""
    blocks = []
    if points0 is not None and len(points0):
        p0 = as_float64(points0, "points0")
        p1 = as_float64(points1, "points1")
        n = p0.shape[0]
        x0 = np.concatenate([p0, np.ones((n, 1))], 1)  # [N, 3]
        lines_p1 = np.zeros((n, 2, 3))
        lines_p1[:, 0, 0] = 1.0
        lines_p1[:, 0, 2] = -p1[:, 0]
        lines_p1[:, 1, 1] = 1.0
        lines_p1[:, 1, 2] = -p1[:, 1]
        blocks.append((lines_p1[:, :, :, None] * x0[:, None, None, :]).reshape(n, 2, 9))
    if lines0 is not None and len(lines0):
        s0 = as_float64(lines0, "lines0")
        m = s0.shape[0]
        e0 = np.concatenate([s0, np.ones((m, 2, 1))], 2)  # [M, 2, 3]
        l1 = line_through_segments(lines1)  # [M, 3]
        blocks.append((l1[:, None, :, None] * e0[:, :, None, :]).reshape(m, 2, 9))
    if not blocks:
        return np.zeros((0, 2, 9))
    return np.concatenate(blocks, 0)


# ------------------------------------------------------------------------------------------ solvers
def denormalize(Hn: np.ndarray, T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
    """``H = T1^-1 Hn T0`` for a batch ``[..., 3, 3]``; T1 is a similarity so its inverse is closed-form."""
    s = T1[0, 0]
    T1inv = np.array([[1.0 / s, 0.0, -T1[0, 2] / s], [0.0, 1.0 / s, -T1[1, 2] / s], [0.0, 0.0, 1.0]])
    return T1inv @ Hn @ T0


def normalize_h(H: np.ndarray) -> np.ndarray:
    """Scale ``[..., 3, 3]`` homographies so that ``H[2, 2] = 1`` (by the Frobenius norm with a positive
    ``H[2, 2]`` sign where ``|H[2, 2]|`` is tiny relative to the norm)."""
    H = np.asarray(H, dtype=np.float64)
    h22 = H[..., 2, 2]
    nrm = np.sqrt((H * H).sum((-1, -2)))
    small = np.abs(h22) <= 1e-12 * nrm
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = np.where(small, np.where(h22 < 0, -nrm, nrm), h22)
        return H / denom[..., None, None]


def solve_minimal_batched(A: np.ndarray, rank_tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Null vectors of a batch of DLT systems ``A`` ``[S, R >= 8, 9]`` (normalised coordinates):
    ``(H [S, 3, 3] unit-norm least-squares null vector, ok [S] bool)``. ``ok`` is False for non-finite
    systems and rank-deficient ones (degenerate samples): 8th singular value (minimal systems: smallest
    diagonal entry of the QR factor of ``A^T``) below ``rank_tol`` times the largest."""
    A = np.asarray(A, dtype=np.float64)
    if A.ndim != 3 or A.shape[2] != 9 or A.shape[1] < 8:
        raise ValueError(f"A must have shape [S, R >= 8, 9], got {A.shape}")
    S = A.shape[0]
    finite = np.isfinite(A).all((1, 2))
    A = np.where(finite[:, None, None], A, 0.0)
    if S == 0:
        return np.zeros((0, 3, 3)), np.zeros(0, bool)
    if A.shape[1] == 8:
        # minimal systems: complete QR of A^T [9, 8]; the 9th column of Q spans the orthogonal complement of
        # the row space of A, i.e. its null space (cheaper than a batched full SVD). A rank-deficient A
        # has a (near-)zero diagonal entry of the triangular factor.
        Q, Rt = np.linalg.qr(np.swapaxes(A, 1, 2), mode="complete")
        h = Q[:, :, 8]
        d = np.abs(np.diagonal(Rt, axis1=1, axis2=2))  # [S, 8]
        ok = finite & (d.min(1) > rank_tol * d.max(1)) & np.isfinite(h).all(1)
        return h.reshape(S, 3, 3), ok
    # tall systems: thin SVD (Vt is already 9 x 9)
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    h = vt[:, -1, :]
    ok = finite & (sv[:, 7] > rank_tol * sv[:, 0]) & np.isfinite(h).all(1)
    return h.reshape(S, 3, 3), ok


def homography_is_degenerate(H: np.ndarray, cond_tol: float = 1e-7) -> np.ndarray:
    """``[...]`` bool, True for non-finite or near-singular (``sigma_min / sigma_max < cond_tol``) numpy
    homographies ``[..., 3, 3]`` (best Hartley-normalised, where a valid H is well-conditioned)."""
    H = np.asarray(H, dtype=np.float64)
    finite = np.isfinite(H).all((-1, -2))
    Hs = np.where(finite[..., None, None], H, 0.0)
    sv = np.linalg.svd(Hs, compute_uv=False)
    return ~finite | (sv[..., 2] <= cond_tol * sv[..., 0])


def solve_homography_dlt(points0: Array | None = None, points1: Array | None = None,
                         lines0: Array | None = None, lines1: Array | None = None,
                         weights: Array | None = None, normalize: bool = True) -> Array | None:
    """Linear (DLT) homography from any mix of >= 4 point and line correspondences: minimal (4, i.e. 8
    equations) or least squares on the algebraic incidence error.

    Args:
        points0, points1: ``[N, 2]`` point matches (or ``None``).
        lines0, lines1: ``[M, 2, 2]`` segment matches (or ``None``): the endpoints of ``lines0[i]`` mapped
            by ``H`` lie on the infinite line through ``lines1[i]``.
        weights: ``[N + M]`` non-negative weights (points first), optional.
        normalize: Hartley-normalise each image (points and endpoints together) before solving.

    Returns:
        ``H`` ``[3, 3]``, ``H[2, 2] = 1`` (numpy float64, a float64 tensor for tensor inputs), or ``None``
        for a degenerate configuration (rank-deficient system, singular H).
    """
    is_t = any(_is_torch(x) for x in (points0, points1, lines0, lines1))
    p0, p1, l0, l1 = validate_pairs(points0, points1, lines0, lines1)
    n, m = len(p0), len(l0)
    if n + m < 4:
        raise ValueError(f"a homography needs >= 4 correspondences, got {n} points + {m} lines")
    T0, T1 = pair_normalizations(p0, p1, l0, l1) if normalize else (np.eye(3), np.eye(3))
    rows = incidence_rows(p0 * T0[0, 0] + T0[:2, 2], p1 * T1[0, 0] + T1[:2, 2],
                          l0 * T0[0, 0] + T0[:2, 2], l1 * T1[0, 0] + T1[:2, 2])
    if weights is not None:
        w = as_float64(weights, "weights").reshape(-1)
        if w.shape[0] != n + m or not np.isfinite(w).all() or (w < 0).any():
            raise ValueError(f"weights must be {n + m} finite non-negative values")
        rows = rows * w[:, None, None]
    rows = rows[np.isfinite(rows).all((1, 2))]
    A = rows.reshape(-1, 9)
    if A.shape[0] < 8:
        return None
    Hn, ok = solve_minimal_batched(A[None])
    if not ok[0] or homography_is_degenerate(Hn[0]):
        return None
    H = normalize_h(denormalize(Hn[0], T0, T1))
    return torch.from_numpy(H) if is_t else H


def validate_pairs(points0, points1, lines0, lines1):
    """Validate and convert to numpy float64: ``p [N, 2]``, ``l [M, 2, 2]`` (empty when None)."""
    if (points0 is None) != (points1 is None):
        raise ValueError("points0 and points1 must be given together")
    if (lines0 is None) != (lines1 is None):
        raise ValueError("lines0 and lines1 must be given together")
    out = []
    for kind, a, b, shape in (("points", points0, points1, "[N, 2]"), ("lines", lines0, lines1, "[M, 2, 2]")):
        tail = (2,) if kind == "points" else (2, 2)
        if a is None:
            out += [np.zeros((0,) + tail)] * 2
            continue
        x0, x1 = as_float64(a, f"{kind}0"), as_float64(b, f"{kind}1")
        for name, x in ((f"{kind}0", x0), (f"{kind}1", x1)):
            if x.ndim != len(tail) + 1 or x.shape[1:] != tail:
                raise ValueError(f"{name} must have shape {shape}, got {x.shape}")
        if x0.shape[0] != x1.shape[0]:
            raise ValueError(f"{kind}0 and {kind}1 differ in length: {x0.shape[0]} vs {x1.shape[0]}")
        if not (np.isfinite(x0).all() and np.isfinite(x1).all()):
            raise ValueError(f"{kind}0/{kind}1 contain NaN or inf")
        out += [x0, x1]
    p0, p1, l0, l1 = out
    return p0, p1, l0, l1


def pair_normalizations(p0, p1, l0, l1) -> tuple[np.ndarray, np.ndarray]:
    """Hartley transforms of image 0 and image 1 computed on points and segment endpoints together."""
    T0 = hartley_normalization(np.concatenate([p0, l0.reshape(-1, 2)], 0))
    T1 = hartley_normalization(np.concatenate([p1, l1.reshape(-1, 2)], 0))
    return T0, T1


# ---------------------------------------------------------------------------------------- residuals
def point_transfer_error(H: np.ndarray, points0: np.ndarray, points1: np.ndarray) -> np.ndarray:
    """Forward transfer error ``||points1 - H(points0)||`` (pixels of image 1) of ``[N, 2]`` matches,
    ``H`` ``[3, 3]`` or ``[B, 3, 3]`` (numpy): ``[N]`` or ``[B, N]`` float64, ``inf`` for points mapped to
    infinity."""
    H = as_float64(H, "H")
    p0 = as_float64(points0, "points0")
    p1 = as_float64(points1, "points1")
    d = warp_points(H, p0) - p1
    e = np.sqrt((d * d).sum(-1))
    return np.where(np.isfinite(e), e, np.inf)


def line_transfer_error(H: np.ndarray, lines0: np.ndarray, lines1: np.ndarray) -> np.ndarray:
    """``d1 + d2``, the distances (pixels) of the two ``H``-mapped endpoints of each segment of image 0 to
    the infinite line through its match in image 1 (the direction of the reference's final least squares,
    docs/reference.md §4 "Refinement"): ``[M]`` (or ``[B, M]``) float64, ``inf`` for undefined lines. It
    measures against a line fitted to two noisy endpoints, extrapolated where segments overlap partly;
    :func:`estimate_homography` scores and refines with :func:`line_endpoint_error` instead."""
    H = as_float64(H, "H")
    l0 = as_float64(lines0, "lines0")
    l1 = line_through_segments(lines1)  # [M, 3]
    e = warp_lines(H, l0) if H.ndim == 2 else warp_lines(H, np.broadcast_to(l0, H.shape[:-2] + l0.shape))
    d = np.abs((e * l1[..., None, :2]).sum(-1) + l1[..., None, 2])  # [..., M, 2]
    r = d.sum(-1)
    return np.where(np.isfinite(r), r, np.inf)


def line_cofactor(H: np.ndarray) -> np.ndarray:
    """Cofactor matrix ``cof(H) = det(H) H^-T`` of ``[..., 3, 3]`` homographies: it maps the lines of image
    0 to the lines of image 1 (``l1 ~ cof(H) l0``) without an inverse, so it stays defined (and
    polynomial in ``H``) for singular ``H``. Columns: ``(c1 x c2, c2 x c0, c0 x c1)`` for the columns
    ``c_k`` of ``H``."""
    H = np.asarray(H, dtype=np.float64)
    c0, c1, c2 = H[..., :, 0], H[..., :, 1], H[..., :, 2]
    return np.stack([np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)], -1)


def line_endpoint_error(H: np.ndarray, lines0: np.ndarray, lines1: np.ndarray) -> np.ndarray:
    """Maximum-likelihood line residual: the signed distances (pixels of image 1) of the two endpoints of
    each image-1 segment ``[M, 2, 2]`` to the line through its image-0 segment mapped by ``H`` ``[3, 3]``
    or ``[B, 3, 3]``: ``[M, 2]`` (or ``[B, M, 2]``) float64, ``nan`` where the image-0 segment has zero
    length or maps to the line at infinity.

    Exact likelihood for Gaussian endpoint noise in image 1 (the image-0 line is a parameter), invariant
    to image-1 endpoints sliding along the line (partial detections); the reference's scoring direction
    (docs/reference.md §4, "Residuals used for scoring"); :func:`line_transfer_error` is the other one.
    """
    H = as_float64(H, "H")
    _check_h(H)
    l0 = as_float64(lines0, "lines0")
    l1 = as_float64(lines1, "lines1")
    if l0.ndim != 3 or l0.shape[1:] != (2, 2) or l0.shape != l1.shape:
        raise ValueError(f"lines0/lines1 must both be [M, 2, 2], got {l0.shape} and {l1.shape}")
    L0 = line_through_segments(l0)  # [M, 3]
    m = np.einsum("...ij,mj->...mi", line_cofactor(H), L0)  # mapped lines [..., M, 3]
    e1 = np.concatenate([l1, np.ones(l1.shape[:2] + (1,))], -1)  # [M, 2, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        n = np.sqrt(m[..., 0] ** 2 + m[..., 1] ** 2)
        d = np.einsum("mek,...mk->...me", e1, m) / n[..., None]
    return np.where(np.isfinite(d), d, np.nan)


def sym_transfer_error(H: Array, points0: Array, points1: Array) -> Array:
    """Symmetric transfer error, mean of the forward (image 1) and backward (image 0) errors of ``[N, 2]``
    matches under ``H`` ``[3, 3]`` (docs/reference.md §3.2, GF ``eval/utils.py``): ``[N]`` pixels, numpy
    float64 or a tensor on the device of a tensor ``points0``."""
    _check_h(H)
    is_t = _is_torch(points0)
    Hn = as_float64(H, "H")
    p0 = as_float64(points0, "points0")
    p1 = as_float64(points1, "points1")
    if p0.shape != p1.shape or p0.ndim != 2 or p0.shape[1] != 2:
        raise ValueError(f"points0/points1 must both be [N, 2], got {p0.shape} and {p1.shape}")
    fwd = point_transfer_error(Hn, p0, p1)
    bwd = point_transfer_error(np.linalg.inv(Hn), p1, p0)
    err = 0.5 * (fwd + bwd)
    if is_t:
        return torch.from_numpy(err).to(device=points0.device,
                                         dtype=points0.dtype if points0.dtype.is_floating_point else None)
    return err


def corner_error(H_est: Array | None, H_gt: Array, image_size: Sequence[float]) -> float:
    """Mean distance (pixels) between the image-0 corners ``(0,0), (W,0), (W,H), (0,H)`` mapped by ``H_est``
    and by ``H_gt`` (docs/reference.md §3.1); ``inf`` when ``H_est`` is ``None`` (failed) or maps a corner
    to infinity."""
    _check_h(H_gt, "H_gt")
    if len(image_size) != 2:
        raise ValueError(f"image_size must be (W, H), got {image_size!r}")
    if H_est is None:
        return float("inf")
    _check_h(H_est, "H_est")
    W, Hh = (float(v) for v in image_size)
    corners = np.array([[0.0, 0.0], [W, 0.0], [W, Hh], [0.0, Hh]])
    a = warp_points(as_float64(H_est, "H_est"), corners)
    b = warp_points(as_float64(H_gt, "H_gt"), corners)
    err = float(np.sqrt(((a - b) ** 2).sum(-1)).mean())
    return err if np.isfinite(err) else float("inf")
