"""Synthetic point / segment matches under a known homography (test helper, not a test module)."""

from __future__ import annotations

import numpy as np

W, HH = 640, 480


def random_homography(rng: np.random.Generator, jitter: float = 80.0) -> np.ndarray:
    """A plausible H (image corners moved by up to ``jitter`` px), ``H[2, 2] = 1``."""
    src = np.array([[0, 0], [W, 0], [W, HH], [0, HH]], float)
    dst = src + rng.uniform(-jitter, jitter, (4, 2))
    # solve the 4-point DLT directly (independent of the code under test)
    A = []
    for (x, y), (u, v) in zip(src, dst, strict=True):
        A.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        A.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    h = np.linalg.svd(np.array(A))[2][-1]
    H = h.reshape(3, 3)
    return H / H[2, 2]


def apply(H, pts):
    q = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], -1) @ H.T
    return q[..., :2] / q[..., 2:]


def random_segments(rng, m, min_len=30.0, max_len=150.0):
    c = rng.uniform([50, 50], [W - 50, HH - 50], (m, 2))
    ang = rng.uniform(0, np.pi, m)
    length = rng.uniform(min_len, max_len, m)
    d = np.stack([np.cos(ang), np.sin(ang)], 1) * (length / 2)[:, None]
    return np.stack([c - d, c + d], 1)


def make_matches(rng, H, n_points, n_lines, outlier_ratio=0.5, noise=0.5, slide=0.2, noise0=0.0, partial=None):
    """Points and segments of image 0 with their matches in image 1.

    Inlier segments of image 1 are the mapped segments with both endpoints slid along the line by up to
    ``slide`` of its length (partial overlap, as LSD gives) plus Gaussian endpoint noise. The first
    ``outlier_ratio`` of each type are replaced by random matches. ``noise0`` adds Gaussian noise to the
    image-0 points and endpoints too. ``partial = (lo, hi)`` replaces every inlier segment of image 1 by
    a random piece of the mapped segment covering a share in ``[lo, hi]`` of it (partial detection; the
    same endpoint noise). Both are drawn last: their defaults give the same draws as before they
    existed. Returns (p0, p1, l0, l1, pin, lin)."""
    p0 = rng.uniform([0, 0], [W, HH], (n_points, 2))
    p1 = apply(H, p0) + rng.normal(0, noise, (n_points, 2))
    po = int(round(n_points * outlier_ratio))
    p1[:po] = rng.uniform([0, 0], [W, HH], (po, 2))
    pin = np.arange(n_points) >= po
    l0 = random_segments(rng, n_lines)
    l1 = apply(H, l0)
    t = rng.uniform(-slide, slide, (n_lines, 2, 1))
    dv = l1[:, 1] - l1[:, 0]
    l1 = np.stack([l1[:, 0] + t[:, 0] * dv, l1[:, 1] + t[:, 1] * dv], 1)
    l1 = l1 + rng.normal(0, noise, l1.shape)
    lo = int(round(n_lines * outlier_ratio))
    l1[:lo] = random_segments(rng, lo)
    lin = np.arange(n_lines) >= lo
    if partial is not None:
        m = apply(H, l0)
        f = rng.uniform(partial[0], partial[1], n_lines)
        a = rng.uniform(0, 1 - f)
        d = m[:, 1] - m[:, 0]
        piece = np.stack([m[:, 0] + a[:, None] * d, m[:, 0] + (a + f)[:, None] * d], 1)
        piece = piece + rng.normal(0, noise, piece.shape)
        l1 = np.where(lin[:, None, None], piece, l1)
    if noise0 > 0:
        p0 = p0 + rng.normal(0, noise0, p0.shape)
        l0 = l0 + rng.normal(0, noise0, l0.shape)
    return p0, p1, l0, l1, pin, lin
