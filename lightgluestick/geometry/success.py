"""The success rule of :func:`~lightgluestick.geometry.ransac.estimate_homography` (rules 2-5).

A model found by the search is returned only when

2. *enough inliers*: ``n = num_point_inliers + num_line_inliers`` (a line counts 1: like a point it gives
   two independent constraints on H) is at least ``required = max(min_inliers, 4 + k)``. ``min_inliers``
   defaults to 8, i.e. 4 correspondences beyond the minimal sample that every hypothesis fits exactly;
   ``k`` is the smallest count of extra inliers that chance explains with probability ``<= 1 %`` over
   all ``T`` hypotheses drawn: ``T * P(Poisson(lam) >= k) <= 0.01``, with ``lam`` the expected number of
   the other matches that fit an arbitrary H within ``threshold`` when the outliers are spread uniformly
   over the bounding box (area ``A``, diagonal ``D``) of the image-1 data: ``pi tau^2 / A`` per point,
   ``D tau^2 / (A len1)`` per line (``len1`` its image-1 length). It grows for dense data or large
   thresholds;
3. the inliers are not a degenerate configuration (all on one line, rank-deficient system);
4. *the search was long enough for that support*, checked only when it stopped at ``max_iters`` or its
   convergence is unknown (``solver="opencv"``): the hypotheses drawn contained an all-inlier sample of
   the returned inliers with probability ``>= 0.01`` (``1 - prod_s (1 - P_s)^{n_s}``, ``P_s`` as in the
   stopping rule). Otherwise the model is a lucky find of the local optimisation (e.g. 9 of 100 true
   inliers and 2 outliers among 2000 matches);
5. *H is well-conditioned over its inliers*: ``sigma_min / sigma_max >= 1e-3`` in coordinates
   Hartley-normalised on the inliers of each image; the horizon of H (the line it sends to infinity) does
   not cross the inliers (``(H x)_3`` has one sign over all inlier points and endpoints of image 0); and H
   preserves orientation (``det H / (H x)_3^3 > 0``: no mirror image), unless ``allow_reflection``.

Rule 1 (a model was found at all) is the search's.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import gammainc

from .homography import denormalize, hartley_normalization
from .problem import HomographyProblem
from .search import SOLVERS

__all__ = ["DEFAULT_MIN_INLIERS", "verify", "chance_inliers", "required_extra", "found_confidence"]

#: default floor of rule 2: 4 correspondences beyond the minimal sample (which any H fits)
DEFAULT_MIN_INLIERS = 8
#: rule 2: at most this probability that chance alone explains the inliers beyond the minimal
#: sample, over all hypotheses drawn (a Bonferroni / a-contrario bound)
_CHANCE_ALPHA = 0.01
#: rule 4: the hypotheses drawn must have contained an all-inlier sample of the returned model's
#: inliers with at least this probability
_MIN_FOUND_CONFIDENCE = 0.01
#: rule 5: smallest accepted sigma_min / sigma_max of H in inlier-normalised coordinates. The
#: ground-truth homographies of Oxford-affine and of the Extreme View Dataset stay well above it
#: (test_real_extreme_homographies_pass_the_rule); models fitted to pure noise fall below it.
_MIN_SV_RATIO = 1e-3


def chance_inliers(prob: HomographyProblem, tau_px: float) -> float:
    """Expected number of correspondences outside a minimal sample that fit an arbitrary homography
    within ``tau_px`` by chance, for outliers spread uniformly over the bounding box of the image-1 data
    (area ``A``, diagonal ``D``): ``pi tau^2 / A`` per point; per line (``d1^2 + d2^2 < tau^2``, its
    midpoint within ``d`` of the mapped line and its angle within ``theta`` of it, an ellipse of area
    ``pi tau^2 / len1`` in ``(d, theta)``, times the density ``D / (pi A)``) ``D tau^2 / (A len1)``."""
    x = np.concatenate([prob.p1, prob.l1.reshape(-1, 2)], 0)
    ext = np.maximum(x.max(0) - x.min(0), tau_px)
    A, D = float(ext[0] * ext[1]), float(np.hypot(*ext))
    p_pt = min(1.0, math.pi * tau_px ** 2 / A)
    len1 = prob.len1[prob.line_ok]
    p_l = np.minimum(1.0, D * tau_px ** 2 / (A * np.maximum(len1, tau_px)))
    K = prob.N + len(len1)
    if K <= 4:
        return 0.0
    return (prob.N * p_pt + float(p_l.sum())) * (K - 4) / K


def required_extra(lam: float, n_hyp: int, kmax: int) -> int:
    """Smallest ``k`` with ``n_hyp * P(Poisson(lam) >= k) <= _CHANCE_ALPHA`` (``kmax + 1`` if none)."""
    if lam <= 0:
        return 0
    # beyond lam + 10 sqrt(lam) + 60 the Poisson tail is < 1e-20: no need to evaluate further
    kmax = min(kmax, int(math.ceil(lam + 10.0 * math.sqrt(lam) + 60.0)))
    k = np.arange(1, kmax + 2)
    tail = gammainc(k, lam)  # P(X >= k) = regularised lower incomplete gamma P(k, lam)
    ok = np.flatnonzero(max(n_hyp, 1) * tail <= _CHANCE_ALPHA)
    return int(k[ok[0]]) if len(ok) else kmax + 1


def found_confidence(prob: HomographyProblem, inl_p: np.ndarray, inl_l: np.ndarray, n_per_solver: np.ndarray) -> float:
    """Probability that ``n_per_solver [4]`` hypotheses of each minimal solver contained at least one
    all-inlier sample of the given inliers: ``1 - prod_s (1 - P_s)^{n_s}``, ``P_s`` hypergeometric as in
    the search loop (``prod_j (I_t - j) / (n_t - j)`` over the ``k_t(s)`` members of each type)."""
    counts = (int(inl_p.sum()), int(inl_l.sum()))
    sizes = (prob.N, prob.Mv)
    log_fail = 0.0
    for (kp, kl), n_s in zip(SOLVERS, n_per_solver, strict=True):
        if n_s <= 0:
            continue
        P = 1.0
        for n_inliers, n, k in zip(counts, sizes, (kp, kl), strict=True):
            for j in range(k):
                P *= max(n_inliers - j, 0) / (n - j) if n > j else 0.0
        log_fail += float(n_s) * (math.log1p(-P) if P < 1.0 else -math.inf)
    return 1.0 - math.exp(log_fail)


def verify(prob: HomographyProblem, Hn: np.ndarray, inl_p: np.ndarray, inl_l: np.ndarray, n_per_solver: np.ndarray,
            min_inliers: int, tol_px: float, allow_reflection: bool, searched_out: bool) -> tuple[str, int]:
    """Rules 2-5 of :func:`estimate_homography`'s success rule. Returns ``(reason, required)``,
    ``reason == ""`` when ``Hn`` (normalised coordinates) passes. ``searched_out``: the search stopped at
    ``max_iters`` (or its convergence is unknown), which enables rule 4."""
    n = int(inl_p.sum()) + int(inl_l.sum())
    n_hyp = int(np.sum(n_per_solver))
    tau_px = math.sqrt(prob.thr2) / prob.s1
    lam = chance_inliers(prob, tau_px)
    extra = required_extra(lam, n_hyp, prob.N + prob.Mv)
    required = max(min_inliers, 4 + extra)
    if n < required:
        why = f"too few inliers ({n} < {required})"
        if 4 + extra > min_inliers:
            why += (f": {extra} beyond the minimal sample are needed to rule out chance support "
                    f"({lam:.3g} matches fit an arbitrary H by chance, {n_hyp} hypotheses)")
        return why, required
    if prob.inlier_set_degenerate(inl_p, inl_l, tol_px):
        return "the inliers are a degenerate configuration (collinear, or too few independent constraints)", required
    if searched_out:
        conf = found_confidence(prob, inl_p, inl_l, n_per_solver)
        if conf < _MIN_FOUND_CONFIDENCE:
            return (f"the best model's support ({n} inliers of {prob.N + prob.Mv}) is too small for the "
                    f"{n_hyp} hypotheses drawn to have sampled it (probability {conf:.2g} < "
                    f"{_MIN_FOUND_CONFIDENCE:g}); raise max_iters"), required
    # conditioning, horizon and orientation over the inliers (pixel H, inlier-normalised coordinates)
    H = denormalize(Hn, prob.T0, prob.T1)
    x0 = np.concatenate([prob.p0[inl_p], prob.l0[inl_l].reshape(-1, 2)], 0)
    x1 = np.concatenate([prob.p1[inl_p], prob.l1[inl_l].reshape(-1, 2)], 0)
    S0, S1 = hartley_normalization(x0), hartley_normalization(x1)
    Hin = denormalize(H, np.linalg.inv(S0), np.linalg.inv(S1))  # S1 H S0^-1
    sv = np.linalg.svd(Hin, compute_uv=False)
    if not sv[2] >= _MIN_SV_RATIO * sv[0]:
        return (f"near-singular homography over its inliers (sigma_min / sigma_max = {sv[2] / sv[0]:.2g} "
                f"< {_MIN_SV_RATIO:g})"), required
    w = np.concatenate([x0 * S0[0, 0] + S0[:2, 2], np.ones((len(x0), 1))], 1) @ Hin[2]  # (H x)_3, normalised
    if not ((w > 0).all() or (w < 0).all()):
        return "the horizon of H (the line it maps to infinity) crosses the inliers", required
    if not allow_reflection and np.linalg.det(Hin) * w[0] <= 0:  # sign of det J = det H / w^3
        return ("H reverses orientation (a mirror image); pass allow_reflection=True if the images may "
                "be mirrored"), required
    return "", required
