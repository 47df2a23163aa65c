"""Shared pieces of the ground-truth generators (private).

Label convention (``docs/reference.md`` §2): a match index ``>= 0``,
:data:`UNMATCHED` (``-1``, trained towards the dustbin) or :data:`IGNORE` (``-2``, weight 0).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from lightgluestick.geometry.homography import warp_points

UNMATCHED: int = -1
IGNORE: int = -2

SizeLike = Sequence[float] | torch.Tensor

# Upper bound on the elements of one [k, n] block of (candidate line pair, sample) in the line
# overlap counts: the candidate pairs are processed in chunks so that memory stays bounded.
_MAX_BLOCK = 1 << 23


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def check_tensor(x, name: str, shape_tail: tuple[int, ...], ndim: int) -> torch.Tensor:
    """``x`` must be a floating tensor of ``ndim`` dims whose trailing dims are ``shape_tail``."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {x.dtype}")
    if x.dim() != ndim or tuple(x.shape[ndim - len(shape_tail):]) != shape_tail:
        dims = ["B", "N", "M", "K"][: ndim - len(shape_tail)] if ndim - len(shape_tail) != 3 else ["B", "H", "W"]
        want = ", ".join(dims + [str(s) for s in shape_tail])
        raise ValueError(f"{name} must have shape [{want}], got {list(x.shape)}")
    return x


def check_batch(name_sizes: Sequence[tuple[str, torch.Tensor]]) -> int:
    """All tensors share the batch size (dim 0) and device."""
    (n0, t0) = name_sizes[0]
    for n, t in name_sizes[1:]:
        if t.shape[0] != t0.shape[0]:
            raise ValueError(f"batch size mismatch: {n0} has {t0.shape[0]}, {n} has {t.shape[0]}")
        if t.device != t0.device:
            raise ValueError(f"device mismatch: {n0} on {t0.device}, {n} on {t.device}")
    return int(t0.shape[0])


def check_mask(mask, name: str, shape: tuple[int, ...], device) -> torch.Tensor:
    """``None`` → all True; otherwise a bool tensor of exactly ``shape``."""
    if mask is None:
        return torch.ones(shape, dtype=torch.bool, device=device)
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor or None, got {type(mask).__name__}")
    if mask.dtype != torch.bool:
        raise TypeError(f"{name} must be a bool tensor, got {mask.dtype}")
    if tuple(mask.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {list(shape)}, got {list(mask.shape)}")
    return mask.to(device)


def check_finite_where(x: torch.Tensor, valid: torch.Tensor, name: str) -> torch.Tensor:
    """Raise if a valid entry of ``x`` ``[B, N, ...]`` is not finite; return ``x`` with the
    invalid (padded) entries replaced by 0 (a copy, the input is never modified)."""
    v = valid.reshape(valid.shape + (1,) * (x.dim() - valid.dim()))
    bad = ~torch.isfinite(x) & v
    if bool(bad.any()):
        raise ValueError(f"{name} contains non-finite values at valid (unmasked) entries")
    return torch.where(v, x, torch.zeros((), dtype=x.dtype, device=x.device))


def check_matrix_batch(m, name: str, size: int, batch: int) -> torch.Tensor:
    """A ``[B, size, size]`` (or ``[size, size]``, broadcast to ``B``) finite float tensor."""
    if not isinstance(m, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(m).__name__}")
    if not m.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {m.dtype}")
    if m.dim() == 2 and tuple(m.shape) == (size, size):
        m = m[None].expand(batch, size, size)
    if m.dim() != 3 or tuple(m.shape[1:]) != (size, size):
        raise ValueError(f"{name} must have shape [B, {size}, {size}], got {list(m.shape)}")
    if m.shape[0] != batch:
        raise ValueError(f"batch size mismatch: {name} has {m.shape[0]}, the points have {batch}")
    if not bool(torch.isfinite(m).all()):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return m


def check_thresholds(**kw: float) -> None:
    for k, v in kw.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or v <= 0:
            raise ValueError(f"{k} must be a positive finite number, got {v!r}")


def invert(m: torch.Tensor, name: str) -> torch.Tensor:
    """Batched inverse that raises on singular matrices."""
    inv, info = torch.linalg.inv_ex(m)
    if bool((info != 0).any()) or not bool(torch.isfinite(inv).all()):
        raise ValueError(f"{name} is singular (not invertible)")
    return inv


def image_sizes(size: SizeLike, name: str, batch: int, like: torch.Tensor) -> torch.Tensor:
    """``(W, H)`` or a ``[B, 2]`` tensor → ``[B, 2]`` float tensor (dtype/device of ``like``)."""
    if isinstance(size, torch.Tensor):
        s = size.to(device=like.device, dtype=like.dtype)
        if s.dim() == 1:
            s = s[None].expand(batch, -1)
    else:
        try:
            s = torch.tensor([float(size[0]), float(size[1])], dtype=like.dtype, device=like.device)
        except (TypeError, IndexError, ValueError) as e:
            raise TypeError(f"{name} must be (W, H) or a [B, 2] tensor, got {size!r}") from e
        if len(size) != 2:
            raise ValueError(f"{name} must be (W, H), got {size!r}")
        s = s[None].expand(batch, -1)
    if s.dim() != 2 or tuple(s.shape) != (batch, 2):
        raise ValueError(f"{name} must be (W, H) or a [{batch}, 2] tensor, got shape {list(s.shape)}")
    if not bool(torch.isfinite(s).all()) or bool((s < 1).any()):
        raise ValueError(f"{name} must hold finite sizes >= 1, got {s.tolist()}")
    return s


# --------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------
def warp(points: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
    """Apply ``H`` ``[B, 3, 3]`` to ``points`` ``[B, ..., 2]`` (:func:`geometry.homography.warp_points`).

    Divides by the exact homogeneous coordinate ``w`` (GF divides by ``w + 1e-5``, §2.1: a
    < 0.01 px difference at 1000 px that we drop). Points sent to infinity (``w == 0``) or
    otherwise non-finite come out as ``+inf`` so that every distance to them is ``inf``.
    """
    shp = points.shape
    out = warp_points(H, points.reshape(shp[0], -1, 2))
    out = torch.where(torch.isfinite(out), out, torch.full_like(out, float("inf")))
    return out.reshape(shp)


def sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Exact pairwise squared distances ``[B, N, 2] x [B, M, 2] -> [B, N, M]`` (no matmul
    expansion, which loses ~0.1 px² at 1000 px in float32)."""
    dx = a[:, :, None, 0] - b[:, None, :, 0]
    dy = a[:, :, None, 1] - b[:, None, :, 1]
    return dx * dx + dy * dy


# --------------------------------------------------------------------------------------------
# point labels (§2.1 / §2.3)
# --------------------------------------------------------------------------------------------
def point_labels(
    dist0: torch.Tensor,
    dist1: torch.Tensor,
    dist: torch.Tensor,
    pos_th: float,
    neg_th: float,
    neg_ok0: torch.Tensor,
    neg_ok1: torch.Tensor,
    valid0: torch.Tensor,
    valid1: torch.Tensor,
):
    """Labels from the distance matrices ``[B, N, M]`` (squared px).

    ``dist`` is the symmetric distance used for the mutual-NN positives (``inf`` for pairs that
    cannot match), ``dist0``/``dist1`` the one-directional distances for the unmatched test.
    ``neg_ok*`` ``[B, N]``/``[B, M]`` gate the unmatched label (depth: valid depth), ``valid*``
    mark real (non-padded) nodes; the rest gets :data:`IGNORE`.
    """
    B, N, M = dist.shape
    dev = dist.device
    if N == 0 or M == 0:
        m0 = torch.full((B, N), UNMATCHED, dtype=torch.long, device=dev)
        m1 = torch.full((B, M), UNMATCHED, dtype=torch.long, device=dev)
        m0 = torch.where(valid0 & neg_ok0, m0, torch.full_like(m0, IGNORE))
        m1 = torch.where(valid1 & neg_ok1, m1, torch.full_like(m1, IGNORE))
        return m0, m1, torch.zeros((B, N, M), dtype=torch.bool, device=dev)
    if not (bool(valid0.all()) and bool(valid1.all())):  # padded nodes take no part
        pair_ok = valid0[:, :, None] & valid1[:, None, :]
        inf = torch.full((), float("inf"), dtype=dist.dtype, device=dev)
        dist = torch.where(pair_ok, dist, inf)
        dist0 = torch.where(pair_ok, dist0, inf)
        dist1 = torch.where(pair_ok, dist1, inf)

    val0, min0 = dist.min(-1)  # [B, N] nearest j of each i
    _, min1 = dist.min(-2)  # [B, M] nearest i of each j
    ar0 = torch.arange(N, device=dev)[None].expand(B, N)
    ar1 = torch.arange(M, device=dev)[None].expand(B, M)
    mutual0 = torch.gather(min1, 1, min0) == ar0
    mutual1 = torch.gather(min0, 1, min1) == ar1
    pos0 = mutual0 & (val0 < pos_th**2)
    val1 = torch.gather(val0, 1, min1)  # dist of the pair (min1[j], j) when mutual
    pos1 = mutual1 & (val1 < pos_th**2)

    neg0 = (dist0.min(-1).values > neg_th**2) & neg_ok0
    neg1 = (dist1.min(-2).values > neg_th**2) & neg_ok1

    m0 = torch.where(pos0, min0, torch.full_like(min0, IGNORE))
    m1 = torch.where(pos1, min1, torch.full_like(min1, IGNORE))
    m0 = torch.where(neg0, torch.full_like(m0, UNMATCHED), m0)
    m1 = torch.where(neg1, torch.full_like(m1, UNMATCHED), m1)
    m0 = torch.where(valid0, m0, torch.full_like(m0, IGNORE))
    m1 = torch.where(valid1, m1, torch.full_like(m1, IGNORE))

    assignment = torch.zeros((B, N, M), dtype=torch.bool, device=dev)
    assignment.scatter_(2, min0[:, :, None], pos0[:, :, None])
    return m0, m1, assignment


# --------------------------------------------------------------------------------------------
# lines (§2.2 / §2.3)
# --------------------------------------------------------------------------------------------
def clip_lines(lines: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """Clip ``[B, L, 2, 2]`` coordinate-wise to ``[0, W-1] x [0, H-1]`` (``size`` ``[B, 2]``)."""
    hi = (size - 1)[:, None, None, :]
    return torch.minimum(lines.clamp(min=0), hi)


def sample_lines(lines: torch.Tensor, n: int) -> torch.Tensor:
    """``n`` points per segment, both endpoints included: ``p1 + k (p2 - p1) / (n - 1)``.
    ``[B, L, 2, 2] -> [B, L, n, 2]``."""
    p1, p2 = lines[:, :, 0], lines[:, :, 1]
    step = (p2 - p1) / (n - 1)
    k = torch.arange(n, dtype=lines.dtype, device=lines.device)
    return p1[:, :, None] + k[None, None, :, None] * step[:, :, None]


def outside(points: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """``points`` ``[B, L, n, 2]`` outside ``[0, W) x [0, H)`` (§2.2 step 4); NaN counts as inside
    (the comparison is False), as in the reference."""
    s = size[:, None, None, :]
    return ((points < 0) | (points >= s)).any(-1)


def close_counts(
    segs: torch.Tensor, samples: torch.Tensor, perp_th: float, sample_mask: torch.Tensor | None = None
) -> torch.Tensor:
    """For each segment ``i`` of ``segs`` ``[B, Ls, 2, 2]`` and each sampled line ``j`` of
    ``samples`` ``[B, Lq, n, 2]`` (already in the image of ``segs``): how many samples lie closer
    than ``perp_th`` to the infinite line of ``i`` and project inside segment ``i``. Samples where
    ``sample_mask`` ``[B, Lq, n]`` is False do not count. Returns int64 ``[B, Ls, Lq]``.

    §2.2 step 5 (GF ``torch_perp_dist``): u = (p2 - p1)/|p2 - p1|, c = q - p2, along = u.c,
    perp = |u x c|; inside when along <= 0 and -along <= |p2 - p1|. The segment length is kept in
    the working dtype (GF casts it to float16, a <= len/2048 rounding we drop). Zero-length
    segments count nothing (their direction is undefined).

    Only the pairs whose bounding boxes (the segment's grown by ``perp_th`` + 1 px) intersect
    are evaluated: a counted sample lies within ``perp_th`` of the segment, so the others are 0.
    """
    B, Ls = segs.shape[:2]
    Lq, n = samples.shape[1:3]
    out = torch.zeros((B, Ls, Lq), dtype=torch.long, device=segs.device)
    if Ls == 0 or Lq == 0 or n == 0:
        return out
    d = segs[:, :, 1] - segs[:, :, 0]
    length = torch.linalg.vector_norm(d, dim=-1)  # [B, Ls]
    nonzero = length > 0
    u = d / torch.where(nonzero, length, torch.ones_like(length))[..., None]
    p2 = segs[:, :, 1]

    grow = perp_th + 1.0
    seg_lo = segs.amin(2) - grow  # [B, Ls, 2]
    seg_hi = segs.amax(2) + grow
    smp_lo = samples.amin(2)  # [B, Lq, 2] (+inf samples make the box unbounded: kept)
    smp_hi = samples.amax(2)
    cand = (
        (seg_lo[:, :, None] <= smp_hi[:, None]) & (smp_lo[:, None] <= seg_hi[:, :, None])
    ).all(-1) & nonzero[:, :, None]
    if sample_mask is not None:
        cand &= sample_mask.any(-1)[:, None, :]
    bi, ii, jj = cand.nonzero(as_tuple=True)
    K = bi.numel()
    step = max(1, _MAX_BLOCK // max(1, n))
    for k0 in range(0, K, step):  # chunks of candidate pairs, to bound memory
        b, i, j = bi[k0:k0 + step], ii[k0:k0 + step], jj[k0:k0 + step]
        c = samples[b, j] - p2[b, i][:, None]  # [k, n, 2]
        ub = u[b, i][:, None]  # [k, 1, 2]
        along = ub[..., 0] * c[..., 0] + ub[..., 1] * c[..., 1]
        perp = (ub[..., 0] * c[..., 1] - ub[..., 1] * c[..., 0]).abs()
        ok = (perp < perp_th) & (along <= 0) & (-along <= length[b, i][:, None])
        if sample_mask is not None:
            ok &= sample_mask[b, j]
        out[b, i, j] = ok.sum(-1)
    return out


def hungarian_line_labels(
    close0: torch.Tensor,
    close1_t: torch.Tensor,
    mask_close: torch.Tensor,
    unmatched0: torch.Tensor,
    unmatched1: torch.Tensor,
    ignore0: torch.Tensor,
    ignore1: torch.Tensor,
):
    """§2.2 steps 8-9: one-to-one assignment maximising the product of the overlap counts.

    ``close0`` ``[B, L0, L1]`` = samples of lines 1 close to segment ``i`` of image 0,
    ``close1_t`` ``[B, L0, L1]`` = samples of lines 0 close to segment ``j`` of image 1 (transposed).
    Returns ``(m0 [B, L0], m1 [B, L1], positive [B, L0, L1])``.
    """
    B, L0, L1 = close0.shape
    dev = close0.device
    m0 = torch.full((B, L0), UNMATCHED, dtype=torch.long, device=dev)
    m1 = torch.full((B, L1), UNMATCHED, dtype=torch.long, device=dev)
    positive = torch.zeros((B, L0, L1), dtype=torch.bool, device=dev)
    if L0 > 0 and L1 > 0:
        bad0 = (unmatched0 | ignore0).cpu().numpy()
        bad1 = (unmatched1 | ignore1).cpu().numpy()
        cost = -(close0 * close1_t).to(torch.float64).cpu().numpy()
        cost[np.broadcast_to(bad0[:, :, None], cost.shape)] = 1e6
        cost[np.broadcast_to(bad1[:, None, :], cost.shape)] = 1e6
        pos_np = np.zeros((B, L0, L1), dtype=bool)
        for b in range(B):  # scipy's Hungarian, one problem per batch item (§2.2 step 8)
            r, c = linear_sum_assignment(cost[b])
            pos_np[b, r, c] = True
        positive = torch.from_numpy(pos_np).to(dev)
        positive &= mask_close
        positive &= ~(unmatched0 | ignore0)[:, :, None]
        positive &= ~(unmatched1 | ignore1)[:, None, :]
        has0, col = positive.to(torch.uint8).max(-1)
        has1, row = positive.to(torch.uint8).max(-2)
        m0 = torch.where(has0.bool(), col, m0)
        m1 = torch.where(has1.bool(), row, m1)
    m0 = torch.where(unmatched0, torch.full_like(m0, UNMATCHED), m0)
    m1 = torch.where(unmatched1, torch.full_like(m1, UNMATCHED), m1)
    m0 = torch.where(ignore0, torch.full_like(m0, IGNORE), m0)
    m1 = torch.where(ignore1, torch.full_like(m1, IGNORE), m1)
    return m0, m1, positive
