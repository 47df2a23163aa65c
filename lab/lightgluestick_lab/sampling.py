"""Random homographies for synthetic training pairs (docs/reference.md §1.1).

The sampler follows glue-factory's ``sample_homography_corners`` (GF ``geometry/homography.py#L17-128``):
a perspective/scale distortion from random corner offsets towards an inner rectangle (``difficulty``),
a random in-plane rotation among ``n_angles`` candidates, then a random translation, all inside the
source image. The homography maps **source-image pixels to patch pixels** with the
``cv2.warpPerspective`` convention (the centre of the top-left pixel is (0, 0), see :mod:`lightgluestick.types`).

Everything here is numpy + OpenCV, driven by an explicit :class:`numpy.random.Generator`: the same
seed gives the same homographies and the same patches.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = [
    "center_patch",
    "is_convex",
    "homography_from_corners",
    "sample_homography_corners",
    "sample_homography_pair",
    "sample_zoom_homographies",
    "sample_rotation_homographies",
    "similarity",
    "warp_pair",
    "warp_points_np",
]


def _check_size(name: str, value) -> tuple[float, float]:
    try:
        w, h = value
        w, h = float(w), float(h)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair (width, height), got {value!r}") from None
    if not (math.isfinite(w) and math.isfinite(h)) or w <= 0 or h <= 0:
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return w, h


def center_patch(shape: tuple[float, float], patch_shape: tuple[float, float] | None = None) -> np.ndarray:
    """Integer corners of a ``patch_shape`` rectangle centred in a ``shape`` rectangle.

    Args:
        shape: ``(W, H)`` of the outer rectangle.
        patch_shape: ``(w, h)`` of the centred rectangle (default: ``shape``).

    Returns:
        ``[4, 2]`` float64 corners in the order (left, bottom), (left, top), (right, top), (right, bottom),
        where "bottom" is the smaller y (GF ``create_center_patch``, §1.1 step 1; ``int`` truncation).
    """
    W, H = shape
    w, h = shape if patch_shape is None else patch_shape
    left, bottom = int((W - w) / 2), int((H - h) / 2)
    right, top = int((W + w) / 2), int((H + h) / 2)
    return np.array([[left, bottom], [left, top], [right, top], [right, bottom]], dtype=np.float64)


def is_convex(polygon: np.ndarray, min_convexity: float = 0.05) -> bool:
    """Whether the cyclic polygon ``[P, 2]`` is convex with every turn at least ``min_convexity``.

    The turn at vertex i is ``z = (x_i - x_{i-1})(y_{i+1} - y_i) - (x_{i+1} - x_i)(y_i - y_{i-1})``; the
    polygon passes when every ``z <= -min_convexity`` (the corner order of :func:`center_patch`; §1.1 step 2).
    """
    p = np.asarray(polygon, dtype=np.float64)
    prev, nxt = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
    z = (p[:, 0] - prev[:, 0]) * (nxt[:, 1] - p[:, 1]) - (nxt[:, 0] - p[:, 0]) * (p[:, 1] - prev[:, 1])
    return bool(np.all(z <= -min_convexity))


def homography_from_corners(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 4-point DLT with ``h33 = 1``: the ``[3, 3]`` float64 homography mapping ``src[k]`` to ``dst[k]``.

    Args:
        src, dst: ``[4, 2]`` (x, y) corners (no three collinear).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != (4, 2) or dst.shape != (4, 2):
        raise ValueError(f"src and dst must be [4, 2], got {src.shape} and {dst.shape}")
    x, y = src[:, 0], src[:, 1]
    u, v = dst[:, 0], dst[:, 1]
    zeros, ones = np.zeros(4), np.ones(4)
    rows_u = np.stack([x, y, ones, zeros, zeros, zeros, -x * u, -y * u], axis=1)
    rows_v = np.stack([zeros, zeros, zeros, x, y, ones, -x * v, -y * v], axis=1)
    A = np.stack([rows_u, rows_v], axis=1).reshape(8, 8)
    b = np.stack([u, v], axis=1).reshape(8)
    try:
        h = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        raise ValueError("degenerate corners: the homography is not defined") from None
    return np.append(h, 1.0).reshape(3, 3)


def warp_points_np(points: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Apply the ``[3, 3]`` homography to ``[..., 2]`` points (float64 out)."""
    p = np.asarray(points, dtype=np.float64)
    ph = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1) @ np.asarray(H, dtype=np.float64).T
    return ph[..., :2] / ph[..., 2:]


def sample_homography_corners(
    shape: tuple[float, float],
    patch_shape: tuple[float, float],
    rng: np.random.Generator,
    difficulty: float = 0.7,
    translation: float = 1.0,
    max_angle: float = 45.0,
    n_angles: int = 10,
    min_convexity: float = 0.05,
    max_tries: int = 10000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample the source quadrilateral of a random patch (docs/reference.md §1.1, steps 1-6).

    Defaults are the LightGlueStick homography config (d = 0.7, max angle 45 deg, 10 angles).

    Args:
        shape: ``(W, H)`` of the source image in pixels.
        patch_shape: ``(pw, ph)`` of the patch.
        rng: the only source of randomness.
        difficulty: ``d`` in [0, 1): the corners move up to ``d/2`` of the image size inwards.
        translation: scale of the random shift (times ``d``).
        max_angle: degrees; candidate angles are ``linspace(-max_angle*d, max_angle*d, n_angles)``.
        n_angles: number of candidate angles (0 disables rotation).
        min_convexity: minimum turn of the normalised quadrilateral (see :func:`is_convex`).
        max_tries: bound of the convexity rejection loop (raises ``RuntimeError`` past it).

    Returns:
        ``H`` ``[3, 3]`` float64 mapping source pixels to patch pixels (``h33 = 1``);
        ``corners`` ``[4, 2]`` the sampled quadrilateral in source pixels (maps to the patch corners
        (0,0), (0,ph), (pw,ph), (pw,0));
        ``coords`` ``[4, 2]`` where the source-image corners (0,0), (0,H), (W,H), (W,0) land in the patch.
    """
    W, H = _check_size("shape", shape)
    _check_size("patch_shape", patch_shape)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not 0.0 <= float(difficulty) < 1.0:
        raise ValueError(f"difficulty must be in [0, 1), got {difficulty}")
    if translation < 0 or n_angles < 0 or max_angle < 0:
        raise ValueError("translation, n_angles and max_angle must be non-negative")
    size = np.array([W, H])
    full = center_patch((W, H))
    inner = center_patch((W, H), (W * (1 - difficulty), H * (1 - difficulty)))
    dst = center_patch(patch_shape)
    span = inner - full

    # Step 2: rejection sampling of a convex quadrilateral between the full and inner rectangles.
    for _ in range(max_tries):
        corners = full + rng.uniform(0.0, 1.0, size=(4, 2)) * span
        if is_convex(corners / size, min_convexity):
            break
    else:
        raise RuntimeError(f"no convex quadrilateral in {max_tries} tries (min_convexity={min_convexity})")

    # Step 3: re-centre on the inner rectangle.
    corners = corners - corners.mean(axis=0, keepdims=True) + inner.mean(axis=0, keepdims=True)

    # Step 4: rotation; candidates 1..n_angles-1 of [0, shuffled angles] are tried in order (§1.1 step 4).
    if n_angles > 0 and difficulty > 0:
        a = math.radians(max_angle) * difficulty
        angles = np.linspace(-a, a, n_angles)
        rng.shuffle(angles)
        rng.shuffle(angles)  # shuffled twice, as the reference does: it consumes the same random numbers
        angles = np.concatenate([[0.0], angles])
        c, s = np.cos(angles), np.sin(angles)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # [n+1, 2, 2] for row vectors
        centre = corners.mean(axis=0, keepdims=True)
        rotated = (corners - centre)[None] @ rot + centre  # [n+1, 4, 2]
        inside = np.all((rotated / size >= 0.0) & (rotated / size < 1.0), axis=(1, 2))
        for idx in range(1, n_angles):
            if inside[idx]:
                corners = rotated[idx]
                break

    # Step 5: translation within the image.
    if translation > 0:
        lo = -corners.min(axis=0)
        hi = size - corners.max(axis=0)
        corners = corners + rng.uniform(lo, hi)[None] * translation * difficulty

    Hm = homography_from_corners(corners, dst)
    coords = warp_points_np(full, Hm)
    return Hm, corners, coords


def sample_homography_pair(
    image: np.ndarray,
    rng: np.random.Generator,
    patch_shape: tuple[int, int] = (640, 480),
    **cfg,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two independent random patches of one image and the homography between them (§1.1 "Pair composition").

    Args:
        image: ``[H, W, C]`` (or ``[H, W]``) float image, typically RGB in [0, 1]; not modified.
        rng: the only source of randomness.
        patch_shape: ``(pw, ph)`` of both patches.
        **cfg: passed to :func:`sample_homography_corners` (``difficulty``, ``translation``, ``max_angle``,
            ``n_angles``, ``min_convexity``).

    Returns:
        ``img0``, ``img1``: ``[ph, pw, C]`` float32 patches (``cv2.warpPerspective``, bilinear, black border);
        ``H_0to1``: ``[3, 3]`` float64 mapping patch-0 pixels to patch-1 pixels (``h33 = 1``).
    """
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image must be a numpy array [H, W, C], got {type(image).__name__}")
    if image.ndim not in (2, 3) or image.shape[0] < 2 or image.shape[1] < 2:
        raise ValueError(f"image must be [H, W] or [H, W, C] with H, W >= 2, got shape {image.shape}")
    if not np.issubdtype(image.dtype, np.floating):
        raise TypeError(f"image must be a float array (e.g. RGB in [0, 1]), got dtype {image.dtype}")
    pw, ph = (int(v) for v in patch_shape)
    _check_size("patch_shape", (pw, ph))
    unknown = set(cfg) - {"difficulty", "translation", "max_angle", "n_angles", "min_convexity"}
    if unknown:
        raise TypeError(f"unknown homography options: {sorted(unknown)}")
    h, w = image.shape[:2]
    src = np.ascontiguousarray(image, dtype=np.float32)
    H0, _, c0 = sample_homography_corners((w, h), (pw, ph), rng, **cfg)
    H1, _, c1 = sample_homography_corners((w, h), (pw, ph), rng, **cfg)
    img0 = cv2.warpPerspective(src, H0, (pw, ph))
    img1 = cv2.warpPerspective(src, H1, (pw, ph))
    if image.ndim == 3 and img0.ndim == 2:  # OpenCV drops a singleton channel axis
        img0, img1 = img0[..., None], img1[..., None]
    # H_0to1 from the landed image corners, as the reference does (GF datasets/homographies.py#L252).
    H_0to1 = homography_from_corners(c0, c1)
    return img0, img1, H_0to1


# ----------------------------------------------------------------------------- evaluation-only pairs
def similarity(scale: float, angle_deg: float, src_centre, dst_centre) -> np.ndarray:
    """``[3, 3]`` map ``x -> scale * R(angle) (x - src_centre) + dst_centre``.

    ``R(a) = [[cos a, -sin a], [sin a, cos a]]`` acts on (x, y) pixel columns (y pointing down), so
    ``angle_deg == math.degrees(math.atan2(M[1, 0], M[0, 0]))``.
    """
    a = math.radians(float(angle_deg))
    c, s = math.cos(a) * scale, math.sin(a) * scale
    sx, sy = (float(v) for v in src_centre)
    dx, dy = (float(v) for v in dst_centre)
    return np.array([[c, -s, dx - c * sx + s * sy], [s, c, dy - s * sx - c * sy], [0.0, 0.0, 1.0]])


def _patch_extent(patch_shape) -> tuple[int, int]:
    pw, ph = (int(v) for v in patch_shape)
    if pw < 2 or ph < 2:
        raise ValueError(f"patch_shape must be at least (2, 2), got {patch_shape!r}")
    return pw, ph


def sample_zoom_homographies(
    shape: tuple[float, float],
    patch_shape: tuple[int, int],
    rng: np.random.Generator,
    min_scale: float = 2.0,
    max_scale: float = 8.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Two views of a source image where view 1 is a region of view 0 ``s`` times smaller, scaled up.

    View 0 is the largest centred rectangle of the patch's aspect ratio in the source, scaled to the
    patch (pixel centres: source ``[0, W-1]`` onto patch ``[0, pw-1]``). View 1 shows the view-0
    region ``[u, u + (pw-1)/s] x [v, v + (ph-1)/s]`` (``u``, ``v`` uniform, the region inside view 0)
    scaled by ``s`` to the whole patch, so ``H_0to1 = [[s, 0, -s u], [0, s, -s v], [0, 0, 1]]``.
    ``s`` is log-uniform in ``[min_scale, max_scale]`` (linear zoom: areas differ by ``s**2``).

    Returns:
        ``H0``, ``H1`` (``[3, 3]``, source pixels -> patch pixels of view 0 / view 1) and ``s``.
    """
    W, H = _check_size("shape", shape)
    pw, ph = _patch_extent(patch_shape)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (math.isfinite(min_scale) and math.isfinite(max_scale) and 1.0 <= min_scale <= max_scale):
        raise ValueError(f"need 1 <= min_scale <= max_scale, got {min_scale!r}, {max_scale!r}")
    k0 = max((pw - 1) / max(W - 1, 1e-9), (ph - 1) / max(H - 1, 1e-9))  # the crop fits in both axes
    pc = ((pw - 1) / 2.0, (ph - 1) / 2.0)
    H0 = similarity(k0, 0.0, ((W - 1) / 2.0, (H - 1) / 2.0), pc)
    s = float(math.exp(rng.uniform(math.log(min_scale), math.log(max_scale))))
    u = rng.uniform(0.0, (pw - 1) * (1.0 - 1.0 / s))
    v = rng.uniform(0.0, (ph - 1) * (1.0 - 1.0 / s))
    Z = np.array([[s, 0.0, -s * u], [0.0, s, -s * v], [0.0, 0.0, 1.0]])
    return H0, Z @ H0, s


def sample_rotation_homographies(
    shape: tuple[float, float],
    patch_shape: tuple[int, int],
    rng: np.random.Generator,
    max_angle: float = 180.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Two views of a source image related by an in-plane rotation about the patch centre.

    Both views show the source disc of radius ``(min(W, H) - 1) / 2 - 1`` px (centre uniform where the
    disc fits) at the same magnification: view 0 upright, view 1 rotated by ``angle`` uniform in
    ``[-max_angle, max_angle]`` degrees. The patch's corners lie on that disc, so no view reaches outside
    the source (no black border) and ``H_0to1`` is exactly the rotation ``similarity(1, angle, pc, pc)``
    about the patch centre ``pc = ((pw-1)/2, (ph-1)/2)``.

    Returns:
        ``H0``, ``H1`` (source pixels -> patch pixels) and the angle in degrees.
    """
    W, H = _check_size("shape", shape)
    pw, ph = _patch_extent(patch_shape)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (math.isfinite(max_angle) and 0.0 <= max_angle <= 180.0):
        raise ValueError(f"max_angle must be in [0, 180] degrees, got {max_angle!r}")
    R = (min(W, H) - 1) / 2.0  # largest disc of pixel centres
    if R <= 2.0:
        raise ValueError(f"source image {shape!r} is too small for a rotation pair")
    pc = ((pw - 1) / 2.0, (ph - 1) / 2.0)
    k = math.hypot(*pc) / (R - 1.0)  # patch corners onto the disc, 1 px inside (bilinear support)
    centre = (rng.uniform(R, W - 1 - R) if W - 1 > 2 * R else R, rng.uniform(R, H - 1 - R) if H - 1 > 2 * R else R)
    angle = float(rng.uniform(-max_angle, max_angle))
    H0 = similarity(k, 0.0, centre, pc)
    return H0, similarity(1.0, angle, pc, pc) @ H0, angle


def warp_pair(image: np.ndarray, H0: np.ndarray, H1: np.ndarray, patch_shape: tuple[int, int]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``cv2.warpPerspective`` of ``image`` (``[H, W(, C)]`` float) by ``H0`` and ``H1`` (bilinear, black border).

    Returns ``img0``, ``img1`` (``[ph, pw(, C)]`` float32) and ``H_0to1 = H1 H0^-1`` (``h33 = 1``).
    """
    if not isinstance(image, np.ndarray) or not np.issubdtype(image.dtype, np.floating):
        raise TypeError("image must be a float numpy array [H, W] or [H, W, C]")
    if image.ndim not in (2, 3) or image.shape[0] < 2 or image.shape[1] < 2:
        raise ValueError(f"image must be [H, W] or [H, W, C] with H, W >= 2, got shape {image.shape}")
    pw, ph = _patch_extent(patch_shape)
    src = np.ascontiguousarray(image, dtype=np.float32)
    img0 = cv2.warpPerspective(src, np.asarray(H0, np.float64), (pw, ph))
    img1 = cv2.warpPerspective(src, np.asarray(H1, np.float64), (pw, ph))
    if image.ndim == 3 and img0.ndim == 2:
        img0, img1 = img0[..., None], img1[..., None]
    Hm = np.asarray(H1, np.float64) @ np.linalg.inv(np.asarray(H0, np.float64))
    return img0, img1, Hm / Hm[2, 2]
