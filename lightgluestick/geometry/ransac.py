"""Hybrid point + line homography RANSAC (layer 1: numpy / scipy only).

:func:`estimate_homography` is an LO-MSAC over four minimal solvers (4 points, 3 points + 1 line,
1 point + 3 lines, 4 lines), all solved by the same 8 x 9 incidence DLT (:mod:`.homography`).

**There is no 2-point + 2-line solver**, although the paper lists one (docs/reference.md §4): 2 point and
2 line matches give only 7 independent constraints. With ``p`` the intersection of the two lines, the
points and ``p`` fix H up to ``diag(alpha, beta, gamma)`` in the basis ``(x_a, x_b, p)``; a line through
``p`` is then mapped according to ``alpha / beta`` alone, so the second line repeats the first line's
constraint and ``gamma`` stays free (the 8 x 9 system has a 2-D null space for every consistent sample;
``tests/geometry/test_homography.py`` checks it). 3 + 1 and 1 + 3 are minimal (three points fix H up to
``diag``, a general line fixes the two ratios; dually for three lines and a point). The facts it follows
are those of the reference hybrid estimator (docs/reference.md §4, HE = rpautrat/homography_est) with the
improvements §4 asks for (Hartley normalisation, mixed solvers, LO on both types, a defined failure):

* residuals (pixels, image 1), both maximum-likelihood for Gaussian noise on the image-1 coordinates:
  point = forward transfer error ``||x1 - H x0||``; line = ``sqrt(d1^2 + d2^2)``, the distances of the two
  *image-1 endpoints* to the infinite image-0 line mapped by ``H`` (``cof(H) l0``; the reference's scoring
  direction, docs/reference.md §4 "Residuals used for scoring"). It does not change when the image-1
  endpoints slide along the line (partial detections) and never extrapolates a line fitted to two
  noisy endpoints. Both squared residuals are ``sigma^2 chi^2_2``, so one threshold ``tau`` is the same
  test for points and lines (the reference uses ``(d1 + d2)^2``, stricter for lines by up to 2x). MSAC
  cost ``sum_i min(r_i^2, tau^2)`` over points and lines with weights (1, 1) (§4 "MSAC score");
* sampling: points uniform, lines with probability proportional to ``sqrt(length)`` of the image-1
  segment, without repetition inside a sample; zero-length segments are never sampled (§4 "Sampling");
* solver choice (Camposeco et al., CVPR 2018): each batch draws its solvers with probability
  proportional to ``P_s``, the chance that solver ``s`` draws an all-inlier sample given the inlier
  counts of the best model so far (uniform until a model exists). ``P_s`` is hypergeometric
  (``prod_j (I_t - j) / (n_t - j)`` over the ``k_t(s)`` members of each type, exact for sampling without
  replacement, unlike ``eps^k``), and the inlier counts ``I_t`` discount the members of the minimal
  sample the best model came from (they fit it whether or not it is right).
  HE's extra ``(1 - P_s)^(n_s - 1)`` factor, which only kicks in after 10 000 runs of a solver, is not
  used; instead 10 % of every batch is spread uniformly over the feasible solvers (exploration, so that
  a first model supported by one type alone does not starve the solvers of the other type). Stop once
  ``prod_s (1 - P_s)^{n_s} <= 1 - confidence`` (every solver's draws count towards the confidence that
  an all-inlier sample has been seen) and at least ``min_iters`` hypotheses were drawn; the last batch
  is sized to what the bound still needs;
* sample checks before solving: no point within ``degeneracy_px`` of the line through two others (either
  image), the oriented constraint for 4 points, no three (nearly) concurrent lines, no sample point on a
  sample line; after solving: rank of the 8 x 9 system, conditioning of H, finiteness;
* LO-MSAC à la Lebeda (§4 "Options"): whenever a batch yields a new best model, iterated least squares
  on the inliers of *both* types, with the squared threshold starting at ``sqrt(2) tau^2`` and shrinking
  linearly to ``tau^2`` at the 4th step;
* final non-linear refinement (``scipy.optimize.least_squares``, Levenberg-Marquardt, analytic
  Jacobian) of the same maximum-likelihood residuals of all inliers (point transfer errors, signed
  endpoint-to-mapped-line distances), kept only if the MSAC cost improves (§4 "Refinement", which
  uses the other line direction); by default on the inliers at ``1.5 tau`` and judged by the MSAC cost
  at that threshold (``refine_scale``; 1 gives HE's rule exactly), see :func:`estimate_homography`;
* the result must pass the success rule of :func:`estimate_homography` (enough inliers beyond the
  minimal sample and beyond what chance explains, a non-degenerate inlier set, an H that is
  well-conditioned, keeps its horizon off the inliers and preserves orientation). Otherwise:
  ``H = None``, ``info["success"] = False`` and ``info["reason"]`` says why.

Hypotheses are generated, checked and scored in batches (``[B, 8, 9]`` QR null vectors; residuals of a
batch from two products, ``vec(H) [B, 9] x [9, 3N]`` for the points and ``vec(cof H) [B, 9] x [9, 4M]``
for the lines, ranked first on a random subset of the matches,
"preemptive" scoring); no Python loop runs over correspondences or hypotheses.
"""

from __future__ import annotations

import math
from typing import Dict, Optional, Tuple, Union

import numpy as np
import torch
from scipy.optimize import least_squares
from scipy.special import gammainc

from .homography import (
    denormalize,
    pair_normalizations,
    validate_pairs,
    hartley_normalization,
    homography_is_degenerate,
    incidence_rows,
    line_cofactor,
    line_through_segments,
    normalize_h,
    solve_minimal_batched,
)

__all__ = ["estimate_homography", "SOLVERS", "ESTIMATORS"]

#: values of ``estimate_homography(solver=...)``. "hybrid" (the default) is this module's estimator;
#: "opencv" (points only) is cv2.findHomography with USAC_MAGSAC: on bench ransac as accurate on points
#: and ~3x faster through estimate_homography. The default stays "hybrid" so that points, lines and
#: both are estimated by one method with one residual and inlier rule, independent of the OpenCV build;
#: the time saved is ~1 % of a matcher forward pass (see estimate_homography).
ESTIMATORS: Tuple[str, ...] = ("hybrid", "opencv")

#: minimal solvers as (number of points, number of lines)
SOLVERS: Tuple[Tuple[int, int], ...] = ((4, 0), (3, 1), (1, 3), (0, 4))
SOLVER_NAMES: Tuple[str, ...] = ("4P", "3P1L", "1P3L", "4L")
_TRIPLES = {3: np.array([[0, 1, 2]]), 4: np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])}
_SQRT2 = math.sqrt(2.0)
#: share of each batch drawn uniformly over the feasible solvers. Without it a first model supported by
#: one type only (say points clustered in a corner, eps_lines = 0) gives every line solver probability 0
#: and the search never samples lines again.
_EXPLORE = 0.1
#: default floor of the success rule: 4 correspondences beyond the minimal sample (which any H fits)
_DEFAULT_MIN_INLIERS = 8
#: success rule: at most this probability that chance alone explains the inliers beyond the minimal
#: sample, over all hypotheses drawn (a Bonferroni / a-contrario bound)
_CHANCE_ALPHA = 0.01
#: success rule after max_iters ran out: the hypotheses drawn must have contained an all-inlier sample of
#: the returned model's inliers with at least this probability (else the model was a lucky find of LO
#: in a search too short for its support: e.g. 9 of 100 true inliers + 2 outliers among 2000 matches)
_MIN_FOUND_CONFIDENCE = 0.01
#: success rule: smallest accepted sigma_min / sigma_max of H in inlier-normalised coordinates. The
#: ground-truth H of Oxford-affine (graf 1-6: 0.27) and of the Extreme View Dataset (down to 0.022 over
#: the overlap of the two images; test_real_extreme_homographies_pass_the_rule) stay well above it;
#: models fitted to pure noise went down to 7e-4.
_MIN_SV_RATIO = 1e-3


class _Problem:
    """Normalised data and batched residuals of one estimation problem (all numpy float64).

    Coordinates are Hartley-normalised per image (``T0``, ``T1``; both similarities, so distances in
    image 1 are pixels times ``s1``). Residuals are measured in image 1: points by the forward transfer
    error, lines by the distances of the two image-1 endpoints to the image-0 line mapped by ``H``
    (:func:`~lightgluestick.geometry.homography.line_endpoint_error`).
    """

    def __init__(self, p0, p1, l0, l1, threshold):
        self.N, self.M = len(p0), len(l0)
        self.p0, self.p1, self.l0, self.l1 = p0, p1, l0, l1
        self.T0, self.T1 = pair_normalizations(p0, p1, l0, l1)
        s0, c0 = self.T0[0, 0], self.T0[:2, 2]
        s1, c1 = self.T1[0, 0], self.T1[:2, 2]
        self.s1 = s1
        self.p0n, self.p1n = p0 * s0 + c0, p1 * s1 + c1
        self.l0n, self.l1n = l0 * s0 + c0, l1 * s1 + c1
        # incidence rows kron(l1, x0) (minimal solvers and the linear LO steps: algebraic, both types)
        self.rows = incidence_rows(self.p0n, self.p1n, self.l0n, self.l1n)  # [N + M, 2, 9]
        # threshold in normalised units of image 1 (T1 is a similarity of scale s1)
        self.thr2 = float((threshold * s1) ** 2)
        self.X0 = np.concatenate([self.p0n, np.ones((self.N, 1))], 1)  # [N, 3] homogeneous image-0 points
        self.L0 = line_through_segments(self.l0n)  # [M, 3] image-0 lines (nan for zero length)
        self.E1 = np.concatenate([self.l1n, np.ones((self.M, 2, 1))], 2)  # [M, 2, 3] image-1 endpoints
        self.L1 = line_through_segments(self.l1n)  # [M, 3], nan for zero-length
        len0 = np.linalg.norm(l0[:, 0] - l0[:, 1], axis=-1) if self.M else np.zeros(0)
        len1 = np.linalg.norm(l1[:, 0] - l1[:, 1], axis=-1) if self.M else np.zeros(0)
        self.len1 = len1
        self.line_ok = (len0 > 1e-6) & (len1 > 1e-6) & np.isfinite(self.L1).all(1) & np.isfinite(self.L0).all(1)
        self.valid_lines = np.flatnonzero(self.line_ok)
        w = np.sqrt(len1[self.valid_lines])  # docs/reference.md §4: lines sampled ∝ sqrt(length of segment 1)
        self.line_w = w / w.sum() if len(w) else w
        self.Mv = len(self.valid_lines)
        # unit 3-vectors of lines in normalised coords (both images) for the concurrency test
        self.lu0 = self.L0 / np.linalg.norm(self.L0, axis=-1, keepdims=True)
        self.lu1 = self.L1 / np.linalg.norm(self.L1, axis=-1, keepdims=True)
        # pixel lines (a^2 + b^2 = 1) for the point-on-line sample test
        self.lpx0 = line_through_segments(l0)
        self.lpx1 = line_through_segments(l1)
        self._smat = {}
        self._sub = None

    # -------------------------------------------------------------------------------- residuals
    def _scoring_matrices(self, dtype) -> Tuple[np.ndarray, np.ndarray]:
        """``(Sp [9, 3N], Sl [9, 4M])`` so that the residuals of a hypothesis are bilinear products.

        Points, against ``vec(H)`` (row-major): the columns ``kron((1, 0, -u), x0)``, ``kron((0, 1, -v), x0)``
        and ``kron((0, 0, 1), x0)`` (blocks of N) give ``(H x0)_1 - u (H x0)_3``, ``(H x0)_2 - v (H x0)_3``
        and ``(H x0)_3``, the transfer error components times ``(H x0)_3`` and that denominator.

        Lines, against ``vec(G)`` with ``G = cof(H)`` (maps image-0 lines to image-1 lines): the columns
        ``kron(e_k, l0)`` for the two image-1 endpoints ``e_k`` give ``e_k^T G l0`` and ``kron((1, 0, 0), l0)``,
        ``kron((0, 1, 0), l0)`` the first two coordinates ``(a, b)`` of the mapped line ``G l0``; the
        endpoint distances are ``e_k^T G l0 / sqrt(a^2 + b^2)``. Unusable lines get ``nan`` columns.
        """
        if dtype not in self._smat:
            x0 = self.X0  # [N, 3]
            num = self.rows[: self.N].reshape(self.N, 2, 9)
            den = np.zeros((self.N, 9))
            den[:, 6:9] = x0
            Sp = np.concatenate([num[:, 0], num[:, 1], den], 0).T  # [9, 3N]
            L0 = np.where(self.line_ok[:, None], self.L0, np.nan)
            e = np.eye(3)
            cols = [np.einsum("mi,mj->mij", self.E1[:, k], L0).reshape(self.M, 9) for k in (0, 1)]
            cols += [np.einsum("i,mj->mij", e[k], L0).reshape(self.M, 9) for k in (0, 1)]
            Sl = np.concatenate(cols, 0).T  # [9, 4M]
            self._smat[dtype] = (np.ascontiguousarray(Sp, dtype=dtype), np.ascontiguousarray(Sl, dtype=dtype))
        return self._smat[dtype]

    @staticmethod
    def _residuals2_from(Hn: np.ndarray, Sp: np.ndarray, Sl: np.ndarray, dtype) -> Tuple[np.ndarray, np.ndarray]:
        B = Hn.shape[0]
        n, m = Sp.shape[1] // 3, Sl.shape[1] // 4
        rp, rl = np.zeros((B, 0), dtype), np.zeros((B, 0), dtype)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # Stacked [B, 1, 9] @ [9, K]: numpy issues one small BLAS call per hypothesis, which BLAS never
            # multi-threads; a single [B, 9] @ [9, K] GEMM is threaded by OpenBLAS and was up to 50x
            # slower on an oversubscribed machine.
            if n:
                C = (Hn.reshape(B, 1, 9).astype(dtype, copy=False) @ Sp)[:, 0]  # [B, 3n]
                iw = 1.0 / C[:, 2 * n:]
                dx, dy = C[:, :n] * iw, C[:, n:2 * n] * iw
                rp = dx * dx + dy * dy
            if m:
                G = line_cofactor(Hn).reshape(B, 1, 9).astype(dtype, copy=False)
                C = (G @ Sl)[:, 0]  # [B, 4m]
                a, b = C[:, 2 * m:3 * m], C[:, 3 * m:]
                rl = (C[:, :m] * C[:, :m] + C[:, m:2 * m] * C[:, m:2 * m]) / (a * a + b * b)
        return rp, rl

    def residuals2(self, Hn: np.ndarray, dtype=np.float64) -> Tuple[np.ndarray, np.ndarray]:
        """Squared residuals (normalised units) of a batch ``Hn [B, 3, 3]``: ``([B, N], [B, M])``, point =
        squared transfer error ``||x1 - H x0||^2``, line = ``d1^2 + d2^2`` (image-1 endpoints to the mapped
        image-0 line). Both are ``sigma^2 chi^2_2`` for Gaussian noise of ``sigma`` per coordinate in
        image 1, so one threshold means the same for both. Undefined values (points sent to infinity,
        unusable lines) are ``nan`` (never inliers; ``np.fmin`` counts them as outliers)."""
        Sp, Sl = self._scoring_matrices(dtype)
        return self._residuals2_from(Hn, Sp, Sl, dtype)

    def cost(self, Hn: np.ndarray, dtype=np.float64, thr2: Optional[float] = None) -> np.ndarray:
        """MSAC cost ``[B]`` (normalised units) of a batch of hypotheses (threshold ``thr2``, default tau^2)."""
        rp, rl = self.residuals2(Hn, dtype)
        t = self.thr2 if thr2 is None else thr2
        return np.fmin(rp, t).sum(1) + np.fmin(rl, t).sum(1)

    def subset_cost(self, Hn: np.ndarray) -> np.ndarray:
        """float32 MSAC cost on the fixed random subset of correspondences (preemptive ranking)."""
        rp, rl = self._residuals2_from(Hn, *self._sub, np.float32)
        t = np.float32(self.thr2)
        return np.fmin(rp, t).sum(1) + np.fmin(rl, t).sum(1)

    def set_subset(self, rng: np.random.Generator, size: int) -> bool:
        """Choose the preemptive scoring subset (points and lines in proportion); False if not worth it."""
        K = self.N + self.M
        if K <= 2 * size:
            return False
        n_p = int(round(size * self.N / K))
        ip = np.sort(rng.choice(self.N, n_p, replace=False)) if n_p else np.zeros(0, np.int64)
        il = np.sort(rng.choice(self.M, size - n_p, replace=False)) if size - n_p else np.zeros(0, np.int64)
        Sp, Sl = self._scoring_matrices(np.float32)
        cp = (np.arange(3)[:, None] * self.N + ip[None]).reshape(-1)
        cl = (np.arange(4)[:, None] * self.M + il[None]).reshape(-1)
        self._sub = (np.ascontiguousarray(Sp[:, cp]), np.ascontiguousarray(Sl[:, cl]))
        return True

    def inliers(self, Hn: np.ndarray, thr2: Optional[float] = None) -> Tuple[np.ndarray, np.ndarray]:
        rp, rl = self.residuals2(Hn[None])
        t = self.thr2 if thr2 is None else thr2
        return rp[0] < t, rl[0] < t

    # ------------------------------------------------------------------------------ least squares
    def lsq(self, inl_p: np.ndarray, inl_l: np.ndarray) -> Optional[np.ndarray]:
        """Linear least squares (DLT) on the inliers of both types; ``None`` if degenerate."""
        rows = np.concatenate([self.rows[: self.N][inl_p], self.rows[self.N:][inl_l & self.line_ok]], 0)
        if rows.shape[0] < 4:
            return None
        H = _null_vector_normal(rows.reshape(-1, 9))
        if H is None or homography_is_degenerate(H):
            return None
        return H

    def refine(self, Hn: np.ndarray, inl_p: np.ndarray, inl_l: np.ndarray) -> Optional[np.ndarray]:
        """Levenberg-Marquardt on the inliers' maximum-likelihood residuals (image 1, normalised units):
        the 2-D transfer error of every inlier point and the signed distances of both image-1 endpoints
        of every inlier line to its mapped image-0 line. ``H`` has 8 free entries (the largest one of the
        start is fixed); analytic Jacobian, vectorised over the correspondences."""
        idx = np.flatnonzero(inl_l & self.line_ok)
        x0p, x1p = self.X0[inl_p], self.p1n[inl_p]  # [n, 3], [n, 2]
        L0, E1 = self.L0[idx], self.E1[idx]  # [m, 3], [m, 2, 3]
        if 2 * len(x0p) + 2 * len(idx) < 8:
            return None
        h0 = Hn.reshape(9) / np.linalg.norm(Hn)
        fix = int(np.argmax(np.abs(h0)))
        free = np.delete(np.arange(9), fix)

        def full(x):
            h = h0.copy()
            h[free] = x
            return h.reshape(3, 3)

        def fun(x):
            return _ml_residuals(full(x), x0p, x1p, L0, E1)

        def jac(x):
            return _ml_jacobian(full(x), x0p, L0, E1)[:, free]

        x_init = h0[free]
        with np.errstate(all="ignore"):
            if not np.isfinite(fun(x_init)).all():
                return None
            try:
                res = least_squares(fun, x_init, jac=jac, method="lm", xtol=1e-10, ftol=1e-10, max_nfev=100)
            except (ValueError, np.linalg.LinAlgError):
                return None
        H = full(res.x)
        if not np.isfinite(H).all() or homography_is_degenerate(H):
            return None
        return H / np.linalg.norm(H)

    # ------------------------------------------------------------------------------- degeneracy
    def inlier_set_degenerate(self, inl_p: np.ndarray, inl_l: np.ndarray, tol_px: float) -> bool:
        """True when the inliers cannot determine a homography: fewer than 4, a rank-deficient incidence
        system, or all inlier points and segment endpoints (nearly) on one line in either image."""
        inl_l = inl_l & self.line_ok
        if int(inl_p.sum()) + int(inl_l.sum()) < 4:
            return True
        rows = np.concatenate([self.rows[: self.N][inl_p], self.rows[self.N:][inl_l]], 0).reshape(-1, 9)
        if _null_vector_normal(rows) is None:
            return True
        for pts, segs in ((self.p0, self.l0), (self.p1, self.l1)):
            x = np.concatenate([pts[inl_p], segs[inl_l].reshape(-1, 2)], 0)
            x = x - x.mean(0)
            # RMS distance to the best-fitting line
            spread = np.linalg.svd(x, compute_uv=False)[-1] / math.sqrt(len(x))
            if spread < tol_px:
                return True
        return False


def _ml_residuals(H: np.ndarray, x0: np.ndarray, x1: np.ndarray, L0: np.ndarray, E1: np.ndarray) -> np.ndarray:
    """Maximum-likelihood residual vector of ``H [3, 3]``: for ``n`` points (``x0 [n, 3]`` homogeneous
    image 0, ``x1 [n, 2]`` image 1) the transfer error components ``(x, y)``, then for ``m`` lines
    (``L0 [m, 3]`` image-0 lines, ``E1 [m, 2, 3]`` homogeneous image-1 endpoints) the signed distances of
    both endpoints to the mapped line ``cof(H) l0``. ``[2n + 2m]``, point-major / line-major."""
    out = []
    if len(x0):
        P = x0 @ H.T
        out.append((P[:, :2] / P[:, 2:3] - x1).reshape(-1))
    if len(L0):
        mline = L0 @ line_cofactor(H).T  # [m, 3] mapped lines
        n = np.sqrt(mline[:, 0] ** 2 + mline[:, 1] ** 2)
        out.append((np.einsum("mek,mk->me", E1, mline) / n[:, None]).reshape(-1))
    return np.concatenate(out) if out else np.zeros(0)


def _ml_jacobian(H: np.ndarray, x0: np.ndarray, L0: np.ndarray, E1: np.ndarray) -> np.ndarray:
    """``[2n + 2m, 9]`` Jacobian of :func:`_ml_residuals` with respect to row-major ``vec(H)``."""
    blocks = []
    if len(x0):
        P = x0 @ H.T
        iw = 1.0 / P[:, 2]
        u, v = P[:, 0] * iw, P[:, 1] * iw
        xs = x0 * iw[:, None]  # x_k / p2
        J = np.zeros((len(x0), 2, 9))
        J[:, 0, 0:3] = xs
        J[:, 0, 6:9] = -u[:, None] * xs
        J[:, 1, 3:6] = xs
        J[:, 1, 6:9] = -v[:, None] * xs
        blocks.append(J.reshape(-1, 9))
    if len(L0):
        # d = e^T m / |m_ab| with m = cof(H) l0, so dd/dm = (e - d (m_a, m_b, 0) / n) / n; m is bilinear in
        # the columns c_j of H: dm/dc_j . delta = v_j x delta with
        # v = (l_1 c_2 - l_2 c_1, l_2 c_0 - l_0 c_2, l_0 c_1 - l_1 c_0). Hence dd/dH[r, j] = (g x v_j)_r.
        mline = L0 @ line_cofactor(H).T
        n = np.sqrt(mline[:, 0] ** 2 + mline[:, 1] ** 2)
        d = np.einsum("mek,mk->me", E1, mline) / n[:, None]  # [m, 2]
        mab = mline / n[:, None]
        mab[:, 2] = 0.0
        g = (E1 - d[..., None] * mab[:, None, :]) / n[:, None, None]  # [m, 2, 3]
        c = H.T  # rows = columns of H
        l_ = L0[:, :, None]  # [m, 3, 1]
        V = np.stack([l_[:, 1] * c[2] - l_[:, 2] * c[1],
                      l_[:, 2] * c[0] - l_[:, 0] * c[2],
                      l_[:, 0] * c[1] - l_[:, 1] * c[0]], 1)  # [m, 3 (j), 3]
        Jl = np.cross(g[:, :, None, :], V[:, None, :, :])  # [m, 2, 3 (j), 3 (r)]
        blocks.append(Jl.transpose(0, 1, 3, 2).reshape(-1, 9))
    return np.concatenate(blocks, 0) if blocks else np.zeros((0, 9))


def _null_vector_normal(A: np.ndarray, rank_tol: float = 1e-6) -> Optional[np.ndarray]:
    """Least-squares null vector of a tall ``A [R, 9]`` through the 9 x 9 normal matrix (well conditioned
    in Hartley-normalised coordinates; ~10x faster than a thin SVD of a few thousand rows). ``None`` when
    the system is rank-deficient: second-smallest singular value < ``rank_tol`` x largest (squared, this
    stays above the ~1e-16 relative round-off of the eigenvalues)."""
    if A.shape[0] < 8 or not np.isfinite(A).all():
        return None
    w, V = np.linalg.eigh(A.T @ A)  # ascending eigenvalues = squared singular values
    if not w[1] > (rank_tol ** 2) * w[-1]:
        return None
    return V[:, 0].reshape(3, 3)


def _sample(rng: np.random.Generator, n: int, k: int, count: int,
            p: Optional[np.ndarray] = None) -> np.ndarray:
    """``[count, k]`` indices in ``[0, n)``, distinct within each row, uniform or with weights ``p``.

    Small populations use Efraimidis–Spirakis keys (weighted sampling without replacement); large ones
    draw with replacement and redraw the rows that repeat an index (for uniform weights this is exactly
    uniform sampling without replacement)."""
    if k == 0 or count == 0:
        return np.zeros((count, k), dtype=np.int64)
    if n <= 512:
        u = rng.random((count, n))
        if p is None:
            keys = u
        else:
            with np.errstate(divide="ignore"):
                keys = np.log(u) / np.maximum(p, 1e-300)  # largest log(u)/w  <=>  largest u^(1/w)
        return np.argpartition(-keys, k - 1, axis=1)[:, :k].astype(np.int64)
    cdf = None if p is None else np.cumsum(p)

    def draw(c):
        if cdf is None:
            return rng.integers(0, n, size=(c, k))
        return np.minimum(np.searchsorted(cdf, rng.random((c, k)) * cdf[-1], side="right"), n - 1)

    idx = draw(count)
    for _ in range(100):
        srt = np.sort(idx, 1)
        bad = np.flatnonzero((srt[:, 1:] == srt[:, :-1]).any(1))
        if len(bad) == 0:
            break
        idx[bad] = draw(len(bad))
    return idx.astype(np.int64)


def _point_triples_ok(P0: np.ndarray, P1: np.ndarray, tol_px: float, oriented: bool) -> np.ndarray:
    """Sample check for the points of minimal samples ``P0, P1 [S, k, 2]`` (pixels), k in {3, 4}: no
    point within ``tol_px`` of the line through two others (in either image) and, for 4 points, the
    oriented constraint (the orientations of all triples flip consistently between the images)."""
    k = P0.shape[1]
    tri = _TRIPLES[k]
    ok = np.ones(P0.shape[0], bool)
    crosses = []
    for P in (P0, P1):
        a, b, c = P[:, tri[:, 0]], P[:, tri[:, 1]], P[:, tri[:, 2]]  # [S, T, 2]
        u, v, w = b - a, c - a, c - b
        cr = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
        longest = np.maximum(np.maximum(np.hypot(u[..., 0], u[..., 1]), np.hypot(v[..., 0], v[..., 1])),
                             np.hypot(w[..., 0], w[..., 1]))
        with np.errstate(divide="ignore", invalid="ignore"):
            height = np.abs(cr) / longest
        ok &= (height > tol_px).all(1)
        crosses.append(np.sign(cr))
    if oriented and k == 4:
        rel = crosses[0] * crosses[1]
        ok &= (rel == rel[:, :1]).all(1)
    return ok


def _points_off_lines(P0: np.ndarray, P1: np.ndarray, L0: np.ndarray, L1: np.ndarray, tol_px: float) -> np.ndarray:
    """Sample check for mixed samples: no point ``P [S, p, 2]`` within ``tol_px`` of a line ``L [S, l, 3]``
    (pixels, ``a^2 + b^2 = 1``) in either image (3P1L with the line through a point, or 1P3L with the point
    on a line, leave a ratio of H undetermined)."""
    ok = np.ones(P0.shape[0], bool)
    for P, L in ((P0, L0), (P1, L1)):
        d = np.abs(np.einsum("spk,slk->spl", P, L[..., :2]) + L[:, None, :, 2])
        ok &= (d > tol_px).all((1, 2))
    return ok


def _line_triples_ok(U0: np.ndarray, U1: np.ndarray, tol: float) -> np.ndarray:
    """Sample check for lines ``U [S, k, 3]`` (unit 3-vectors, normalised coordinates), k in {3, 4}: no
    three lines (nearly) concurrent in either image (dual of collinear points), ``|det| > tol``."""
    tri = _TRIPLES[U0.shape[1]]
    ok = np.ones(U0.shape[0], bool)
    for U in (U0, U1):
        det = np.linalg.det(np.stack([U[:, tri[:, 0]], U[:, tri[:, 1]], U[:, tri[:, 2]]], -2))  # [S, T]
        ok &= (np.abs(det) > tol).all(1)
    return ok


def _to_output(H: Optional[np.ndarray], info: dict, like: Optional[torch.Tensor]):
    if like is None:
        return H, info
    dtype = like.dtype if like.dtype.is_floating_point else torch.float64
    Ht = None if H is None else torch.as_tensor(H, dtype=dtype, device=like.device)
    for key in ("point_inliers", "line_inliers"):
        info[key] = torch.as_tensor(info[key], device=like.device)
    return Ht, info


def estimate_homography(
    points0=None,
    points1=None,
    lines0=None,
    lines1=None,
    threshold: float = 2.0,
    seed: Union[int, np.random.Generator, None] = None,
    max_iters: int = 10000,
    min_iters: int = 100,
    confidence: float = 0.9999,
    refine: bool = True,
    batch_size: int = 256,
    lo_iters: int = 10,
    solvers: Optional[Tuple[str, ...]] = None,
    degeneracy_px: Optional[float] = None,
    preemptive: int = 256,
    refine_scale: float = 1.5,
    min_inliers: Optional[int] = None,
    allow_reflection: bool = False,
    solver: str = "hybrid",
) -> Tuple[Optional[Union[np.ndarray, torch.Tensor]], Dict]:
    """Robust homography from point and/or line-segment matches (hybrid LO-MSAC, see the module doc).

    **Success rule.** ``info["success"]`` is True (and ``H`` returned) only when all of these hold;
    otherwise ``H = None`` and ``info["reason"]`` names the first that failed:

    1. a model was found (not every minimal sample was degenerate);
    2. *enough inliers*: ``n = num_point_inliers + num_line_inliers`` (a line counts 1: like a point it
       gives two independent constraints on H) is at least ``required = max(min_inliers, 4 + k)``.
       ``min_inliers`` defaults to 8, i.e. 4 correspondences beyond the minimal sample that every
       hypothesis fits exactly; ``k`` is the *support* criterion, the smallest count of extra inliers
       that chance explains with probability ``<= 1 %`` over all ``T`` hypotheses drawn:
       ``T * P(Poisson(lam) >= k) <= 0.01``, with ``lam`` the expected number of the other matches
       that fit an arbitrary H within ``threshold`` when the outliers are spread uniformly over the
       bounding box (area ``A``, diagonal ``D``) of the image-1 data: ``pi tau^2 / A`` per point,
       ``D tau^2 / (A len1)`` per line (``len1`` its image-1 length). For 2000 points over
       640 x 480 at 2 px and 10 000 hypotheses ``k`` is 4 or 5 (``required`` 8 or 9); it grows for
       dense data or large thresholds;
    3. the inliers are not a degenerate configuration (all on one line, rank-deficient system);
    4. *the search was long enough for that support*, checked only when it stopped at ``max_iters``
       (``info["converged"]`` False) or its convergence is unknown (``solver="opencv"``): the
       hypotheses drawn contained an all-inlier sample of the returned inliers with probability
       ``>= 0.01`` (``1 - prod_s (1 - P_s)^{n_s}``, ``P_s`` as in the stopping rule). Otherwise the
       model is a lucky find of the local optimisation, e.g. 9 of 100 true inliers and 2 outliers among
       2000 matches (a 170 px corner error); with 10 000 hypotheses this asks for an inlier ratio of
       about 3 % among points;
    5. *H is well-conditioned over its inliers*: ``sigma_min / sigma_max >= 1e-3`` in coordinates
       Hartley-normalised on the inliers of each image; the horizon of H (the line it sends to
       infinity) does not cross the inliers (``(H x)_3`` has one sign over all inlier points and
       endpoints of image 0); and H preserves orientation (``det H / (H x)_3^3 > 0``: no mirror image),
       unless ``allow_reflection``.

    A failure after ``max_iters`` gives a reason starting with ``"max iterations (...) reached without a
    model reaching the confidence ..."``; a model found before the confidence bound was reached but that
    passes 2-5 is a success with ``converged`` False (it is supported; a better one may exist).

    **solver.** ``"hybrid"`` (default): this module's estimator, any mix of points and lines.
    ``"opencv"``: ``cv2.findHomography`` with USAC_MAGSAC (points only; asking for it with lines is a
    ValueError), then the same inlier definition, success rule and result layout (``iterations`` 0 and
    ``converged`` None: OpenCV reports neither; ``refine``, ``lo_iters``, ``solvers``, ``batch_size``,
    ``preemptive``, ``refine_scale`` do not apply; ``seed`` must be an int or None (OpenCV's generator
    state, None = 0); USAC rejects orientation-reversing samples, so it never finds a mirrored H,
    whatever ``allow_reflection`` says). Measured by ``bench ransac`` (2000 points,
    50 % outliers, 1 px noise, 25 problems, 2 threads of a shared 2-core CPU): on points, opencv is about
    3x faster through this function (8.5 vs 23.9 ms; the bare cv2 call 2.3 ms) and as accurate (median
    per-problem corner error 1.01x vs 1.06x the least-squares fit on the true inliers; 1.017x vs 1.021x
    over 60 problems), and at 95 % outliers it found the model in 2 of 8 scenes where ``"hybrid"``
    found none (all other cases: failures, never a wrong success). **The default stays "hybrid"**:
    one estimator, residual and inlier rule for points, lines and both, so that the evaluation's
    points / lines / points + lines columns differ by the matches only; results that depend on this
    code alone, not on the OpenCV build; and the ~20 ms saved are about 1 % of a matcher forward pass
    (1.9 s at 2048 keypoints on the same machine, docs/results.md). Use ``"opencv"`` for points-only
    calls where that time matters.

    Args:
        points0, points1: ``[N, 2]`` matched points (x, y) pixels in image 0 / image 1, or ``None``.
        lines0, lines1: ``[M, 2, 2]`` matched segments (endpoints) in image 0 / image 1, or ``None``.
            Endpoint order does not matter (the line residual is measured against infinite lines), and
            the image-1 endpoints may slide along the line (partial detections).
        threshold: inlier threshold ``tau`` in pixels of image 1: a point is an inlier when its transfer
            error is below ``tau``, a line when ``d1^2 + d2^2 < tau^2`` (``d_k``: distance of its image-1
            endpoint ``k`` to the mapped image-0 line).
        seed: int / ``numpy.random.Generator`` / ``None``; the same seed gives the same result.
        max_iters: maximal number of hypotheses.
        min_iters: minimal number of hypotheses before the confidence test may stop the loop (hypotheses
            are drawn in batches of ``batch_size``, so at least one batch is always drawn).
        confidence: stop once an all-inlier sample has been drawn with this probability.
        refine: run the final non-linear least squares on all inliers.
        refine_scale: the refinement uses the inliers at ``refine_scale * threshold`` (re-selected up to
            3 times) and is kept only if the MSAC cost at that threshold improves. 1.0 reproduces the
            reference rule (inliers and MSAC at ``threshold``); the default 1.5 stops a tight threshold
            (about 2 sigma of the noise) from truncating the inlier noise distribution, which biases the
            fit (see ``bench ransac``: with it the median corner error is that of a least-squares fit on
            the true inliers).
        batch_size: hypotheses generated and scored at once.
        lo_iters: least-squares steps of each local optimisation (0 disables LO).
        solvers: subset of ``("4P", "3P1L", "1P3L", "4L")`` to use (default: all feasible; "2P2L" is
            refused: it is not a minimal configuration, see the module docstring).
        degeneracy_px: a sample whose points include one within this distance (pixels) of the line
            through two others is degenerate; also the minimal RMS spread of the final inliers around
            a line. Default ``threshold / 2``.
        preemptive: with more than twice this many correspondences, every batch is first ranked on a
            fixed random subset of this many (points and lines in proportion) and only its best
            ``max(16, batch_size / 8)`` hypotheses are scored on all data; 0 scores everything.
        min_inliers: the floor of rule 2 (default 8; at least 4). 4 accepts an exactly determined H
            (4 correspondences, nothing to verify it with).
        allow_reflection: accept orientation-reversing H (mirrored images); rule 5.
        solver: ``"hybrid"`` or ``"opencv"`` (see above).

    Returns:
        ``(H, info)``. ``H`` ``[3, 3]`` maps image 0 to image 1, ``H[2, 2] = 1`` (numpy float64; a tensor
        with the dtype/device of ``points0`` or ``lines0`` when they are tensors), or ``None`` on failure.
        ``info``: ``success`` (bool), ``reason`` (why it failed, else ``""``), ``point_inliers`` ``[N]``
        bool, ``line_inliers`` ``[M]`` bool (empty masks on failure), ``num_point_inliers``,
        ``num_line_inliers``, ``required_inliers`` (rule 2's count; 0 before it is evaluated),
        ``iterations`` (hypotheses drawn), ``converged`` (the confidence bound was met before
        ``max_iters``), ``score`` (MSAC cost ``sum min(r^2, tau^2)`` in pixels^2, lower is better;
        ``inf`` on failure), ``solver_counts`` (hypotheses per minimal solver), ``lo_runs``, ``refined``
        (the refinement was kept), ``degenerate_samples``, ``solver``.

    Raises:
        ValueError / TypeError: bad shapes, mismatched lengths, NaN/inf, bad parameters, ``solver`` not
        one of the two, ``solver="opencv"`` with lines.
    """
    like = next((x for x in (points0, lines0, points1, lines1) if isinstance(x, torch.Tensor)), None)
    p0, p1, l0, l1 = validate_pairs(points0, points1, lines0, lines1)
    if not (isinstance(threshold, (int, float, np.floating)) and not isinstance(threshold, bool)
            and math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a positive finite number of pixels, got {threshold!r}")
    if not (isinstance(confidence, (int, float, np.floating)) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    for name, v, lo in (("max_iters", max_iters, 1), ("min_iters", min_iters, 0), ("batch_size", batch_size, 1),
                        ("lo_iters", lo_iters, 0), ("preemptive", preemptive, 0)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if min_inliers is None:
        min_inliers = _DEFAULT_MIN_INLIERS
    elif not isinstance(min_inliers, (int, np.integer)) or isinstance(min_inliers, bool) or min_inliers < 4:
        raise ValueError(f"min_inliers must be an integer >= 4 (a homography has 8 degrees of freedom), "
                         f"got {min_inliers!r}")
    if not isinstance(allow_reflection, (bool, np.bool_)):
        raise TypeError(f"allow_reflection must be a bool, got {type(allow_reflection).__name__}")
    if not isinstance(solver, str) or solver not in ESTIMATORS:
        raise ValueError(f"solver must be one of {ESTIMATORS}, got {solver!r}")
    if solvers is None:
        enabled = np.ones(len(SOLVERS), bool)
    else:
        if isinstance(solvers, str):
            solvers = (solvers,)
        if "2P2L" in solvers:
            raise ValueError("2P2L is not a minimal solver: 2 points + 2 lines give only 7 independent "
                             "constraints on H (see lightgluestick.geometry.ransac)")
        unknown = set(solvers) - set(SOLVER_NAMES)
        if unknown:
            raise ValueError(f"unknown solvers {sorted(unknown)}; choose among {SOLVER_NAMES}")
        enabled = np.array([n in solvers for n in SOLVER_NAMES])
    if not (isinstance(refine_scale, (int, float, np.floating)) and 1.0 <= refine_scale < math.inf):
        raise ValueError(f"refine_scale must be a finite number >= 1, got {refine_scale!r}")
    if degeneracy_px is not None and not (isinstance(degeneracy_px, (int, float, np.floating))
                                          and math.isfinite(degeneracy_px) and degeneracy_px >= 0):
        raise ValueError(f"degeneracy_px must be a finite number >= 0 or None, got {degeneracy_px!r}")
    tol_px = 0.5 * threshold if degeneracy_px is None else float(degeneracy_px)

    N, M = len(p0), len(l0)
    info = {
        "success": False,
        "reason": "",
        "point_inliers": np.zeros(N, bool),
        "line_inliers": np.zeros(M, bool),
        "num_point_inliers": 0,
        "num_line_inliers": 0,
        "required_inliers": 0,
        "iterations": 0,
        "converged": False,
        "score": float("inf"),
        "solver_counts": {n: 0 for n in SOLVER_NAMES},
        "lo_runs": 0,
        "refined": False,
        "degenerate_samples": 0,
        "solver": solver,
    }
    if solver == "opencv":
        if M:
            raise ValueError(f"solver='opencv' takes points only, got {M} line matches; lines need "
                             f"solver='hybrid'")
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise TypeError(f"solver='opencv' needs an int seed (OpenCV's generator state) or None, got "
                            f"{type(seed).__name__}")
        info["converged"] = None
        if N < 4:
            info["reason"] = f"fewer than 4 point matches ({N})"
            return _to_output(None, info, like)
        prob = _Problem(p0, p1, l0, l1, float(threshold))
        Hn = _opencv_magsac(p0, p1, prob, float(threshold), int(max_iters), float(confidence),
                            0 if seed is None else int(seed))
        if Hn is None:
            info["reason"] = "OpenCV USAC_MAGSAC found no homography"
            return _to_output(None, info, like)
        # OpenCV reports neither its count nor whether it converged: bound the tests by the most it may draw
        n_per_solver = np.array([int(max_iters), 0, 0, 0])
    else:
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        if N + M < 4:
            info["reason"] = f"fewer than 4 correspondences ({N} points + {M} lines)"
            return _to_output(None, info, like)
        prob = _Problem(p0, p1, l0, l1, float(threshold))
        Hn = _hybrid_search(prob, rng, info, enabled, tol_px, max_iters=max_iters, min_iters=min_iters,
                            confidence=confidence, batch_size=batch_size, lo_iters=lo_iters,
                            preemptive=preemptive, refine=refine, refine_scale=float(refine_scale))
        if Hn is None:
            return _to_output(None, info, like)
        n_per_solver = np.array([info["solver_counts"][n] for n in SOLVER_NAMES])

    inl_p, inl_l = prob.inliers(Hn)
    inl_l = inl_l & prob.line_ok
    reason, required = _verify(prob, Hn, inl_p, inl_l, n_per_solver, int(min_inliers), tol_px,
                               bool(allow_reflection), searched_out=info["converged"] is not True)
    info["required_inliers"] = required
    if reason and info["converged"] is not True:
        reason = (f"max iterations ({max_iters}) reached without a model reaching the confidence "
                  f"{confidence}: {reason}")
    if reason:
        info["reason"] = reason
        return _to_output(None, info, like)
    H = normalize_h(denormalize(Hn, prob.T0, prob.T1))
    if not np.isfinite(H).all():
        info["reason"] = "non-finite homography"
        return _to_output(None, info, like)
    info.update(
        success=True,
        point_inliers=inl_p,
        line_inliers=inl_l,
        score=float(prob.cost(Hn[None])[0] / prob.s1 ** 2),
        num_point_inliers=int(inl_p.sum()),
        num_line_inliers=int(inl_l.sum()),
    )
    return _to_output(H, info, like)


def _hybrid_search(prob: _Problem, rng: np.random.Generator, info: dict, enabled: np.ndarray, tol_px: float, *,
                   max_iters: int, min_iters: int, confidence: float, batch_size: int, lo_iters: int,
                   preemptive: int, refine: bool, refine_scale: float) -> Optional[np.ndarray]:
    """The hybrid LO-MSAC loop and the final refinement. Returns the best normalised ``Hn`` (or ``None``
    with ``info["reason"]`` set) and fills the search statistics of ``info``."""
    N = prob.N
    p0, p1 = prob.p0, prob.p1
    kp = np.array([s[0] for s in SOLVERS])
    kl = np.array([s[1] for s in SOLVERS])
    feasible = enabled & (kp <= N) & (kl <= prob.Mv)
    if not feasible.any():
        info["reason"] = (f"no feasible minimal solver ({N} points, {prob.Mv} usable lines, "
                          f"solvers {[n for n, e in zip(SOLVER_NAMES, enabled) if e]})")
        return None

    best_H, best_cost = None, np.inf
    eps = None  # inlier ratios (points, lines) of the best model
    n_s = np.zeros(len(SOLVERS), np.int64)
    iters = n_degen = lo_runs = 0
    converged = False
    log_stop = math.log(1.0 - confidence)

    n_type = (N, prob.Mv)

    def success_probs():
        # probability that a sample of each solver is all-inlier: hypergeometric (sampling without
        # replacement; matters when a type has only a few matches), with the inlier counts eps * n
        if eps is None:
            return np.full(len(SOLVERS), 0.5 ** 4)
        P = np.ones(len(SOLVERS))
        for e, n, k in zip(eps, n_type, (kp, kl)):
            for j in range(int(k.max())):  # <= 4 factors
                f = max(e * n - j, 0.0) / (n - j) if n > j else 0.0
                P = np.where(k > j, P * f, P)
        return P

    def update_eps(Hn, solver):
        # inlier ratios of the best model, discounting the members of the minimal sample it came from
        # (they fit exactly whether or not the model is right: with 3 lines, any 1P3L model would
        # otherwise claim eps_lines = 1 and attract all the sampling)
        ip, il = prob.inliers(Hn)
        out = []
        for cnt, n, k in ((int(ip.sum()), N, int(kp[solver])), (int((il & prob.line_ok).sum()), prob.Mv, int(kl[solver]))):
            out.append(max(cnt - k, 0) / (n - k) if n > k else 0.0)
        return tuple(out)

    # tiny problems: once every distinct minimal sample has very likely been drawn (5x their number:
    # each is missed with probability < 1 %), more iterations cannot find anything new
    n_distinct = sum(math.comb(N, int(a)) * math.comb(prob.Mv, int(b))
                     for a, b, f in zip(kp, kl, feasible) if f)
    use_subset = preemptive > 0 and prob.set_subset(rng, int(preemptive))
    B = int(min(batch_size, max_iters))
    while iters < max_iters:
        ps = np.where(feasible, success_probs(), 0.0)
        uni = feasible / feasible.sum()
        ps = uni if ps.sum() <= 0 else (1.0 - _EXPLORE) * ps / ps.sum() + _EXPLORE * uni
        ps = np.clip(ps, 0.0, None)
        ps = np.minimum(ps / ps.sum(), 1.0)
        counts = rng.multinomial(B, ps)
        A_list, ok_list, sid_list = [], [], []
        for si in np.flatnonzero(counts):  # loop over the (<= 4) solvers of the batch
            c, (np_, nl) = int(counts[si]), SOLVERS[si]
            ip = _sample(rng, N, np_, c)
            il = prob.valid_lines[_sample(rng, prob.Mv, nl, c, prob.line_w)] if nl else np.zeros((c, 0), np.int64)
            A = np.concatenate([prob.rows[ip], prob.rows[N + il]], 1).reshape(c, 8, 9)
            ok = np.ones(c, bool)
            if np_ >= 3:
                ok &= _point_triples_ok(p0[ip], p1[ip], tol_px, oriented=True)
            if nl >= 3:
                ok &= _line_triples_ok(prob.lu0[il], prob.lu1[il], 1e-4)
            if np_ and nl:
                ok &= _points_off_lines(p0[ip], p1[ip], prob.lpx0[il], prob.lpx1[il], tol_px)
            A_list.append(A)
            ok_list.append(ok)
            sid_list.append(np.full(c, si))
        n_s += counts
        iters += B
        A = np.concatenate(A_list, 0)
        ok = np.concatenate(ok_list, 0)
        sid = np.concatenate(sid_list, 0)[ok]
        Hs, ok_svd = solve_minimal_batched(A[ok])
        good = ok_svd & ~homography_is_degenerate(Hs)
        Hs, sid = Hs[good], sid[good]
        n_degen += B - len(Hs)
        if len(Hs):
            topk = max(16, B // 8)
            if use_subset and len(Hs) > topk:
                # preemptive scoring: rank the batch on a fixed random subset of ~`preemptive`
                # correspondences (float32), score only the best `topk` on all of them (float64)
                keep = np.argpartition(prob.subset_cost(Hs), topk - 1)[:topk]
                Hs, sid = Hs[keep], sid[keep]
            costs = prob.cost(Hs)
            j = int(np.argmin(costs))
            if costs[j] < best_cost:
                cand, cand_cost = Hs[j], float(costs[j])
                if lo_iters > 0:
                    lo_runs += 1
                    cand, cand_cost = _local_optimisation(prob, cand, cand_cost, lo_iters)
                best_H, best_cost = cand, cand_cost
                eps = update_eps(best_H, int(sid[j]))
        B = int(min(batch_size, max_iters - iters))
        if iters >= 5 * n_distinct and iters >= min_iters:
            converged = True  # every distinct minimal sample has (very likely) been tried
            break
        if best_H is not None:
            P = np.clip(success_probs(), 0.0, 1.0)
            with np.errstate(divide="ignore"):
                used = n_s > 0
                log_fail = float((n_s[used] * np.log1p(-P[used])).sum())
                if log_fail <= log_stop and iters >= min_iters:
                    converged = True
                    break
                # size the next batch to what the confidence bound still needs (in expectation under the
                # current solver mix), so that the last batch does not overshoot
                act = ps > 0
                rate = float((ps[act] * np.log1p(-P[act])).sum())  # expected log-failure per hypothesis
            if rate < 0 and math.isfinite(rate) and math.isfinite(log_fail):
                need = math.ceil((log_stop - log_fail) / rate)
                B = int(min(B, max(need, min_iters - iters, 16)))

    info["iterations"] = int(iters)
    info["converged"] = bool(converged)
    info["solver_counts"] = {n: int(c) for n, c in zip(SOLVER_NAMES, n_s)}
    info["degenerate_samples"] = int(n_degen)
    info["lo_runs"] = int(lo_runs)
    if best_H is None:
        info["reason"] = f"every sample was degenerate ({iters} drawn)"
        return None

    if refine:
        # LM on the inliers at refine_scale * tau, re-selecting them up to 3 times; kept only if the MSAC
        # cost at that threshold improves (refine_scale = 1: exactly HE's rule, docs/reference.md §4)
        t2r = prob.thr2 * float(refine_scale) ** 2
        c_start = c_cur = float(prob.cost(best_H[None], thr2=t2r)[0])
        H_cur = best_H
        for _ in range(1 if refine_scale == 1 else 3):
            ip, il = prob.inliers(H_cur, t2r)
            Hr = prob.refine(H_cur, ip, il)
            if Hr is None:
                break
            c = float(prob.cost(Hr[None], thr2=t2r)[0])
            if not c < c_cur:
                break
            H_cur, c_cur = Hr, c
        if c_cur < c_start:
            best_H = H_cur
            info["refined"] = True
    return best_H


def _chance_inliers(prob: _Problem, tau_px: float) -> float:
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


def _required_extra(lam: float, n_hyp: int, kmax: int) -> int:
    """Smallest ``k`` with ``n_hyp * P(Poisson(lam) >= k) <= _CHANCE_ALPHA`` (``kmax + 1`` if none)."""
    if lam <= 0:
        return 0
    # beyond lam + 10 sqrt(lam) + 60 the Poisson tail is < 1e-20: no need to evaluate further
    kmax = min(kmax, int(math.ceil(lam + 10.0 * math.sqrt(lam) + 60.0)))
    k = np.arange(1, kmax + 2)
    tail = gammainc(k, lam)  # P(X >= k) = regularised lower incomplete gamma P(k, lam)
    ok = np.flatnonzero(max(n_hyp, 1) * tail <= _CHANCE_ALPHA)
    return int(k[ok[0]]) if len(ok) else kmax + 1


def _found_confidence(prob: _Problem, inl_p: np.ndarray, inl_l: np.ndarray, n_per_solver: np.ndarray) -> float:
    """Probability that ``n_per_solver [4]`` hypotheses of each minimal solver contained at least one
    all-inlier sample of the given inliers: ``1 - prod_s (1 - P_s)^{n_s}``, ``P_s`` hypergeometric as in
    the search loop (``prod_j (I_t - j) / (n_t - j)`` over the ``k_t(s)`` members of each type)."""
    counts = (int(inl_p.sum()), int(inl_l.sum()))
    sizes = (prob.N, prob.Mv)
    log_fail = 0.0
    for (kp, kl), n_s in zip(SOLVERS, n_per_solver):
        if n_s <= 0:
            continue
        P = 1.0
        for I, n, k in zip(counts, sizes, (kp, kl)):
            for j in range(k):
                P *= max(I - j, 0) / (n - j) if n > j else 0.0
        log_fail += float(n_s) * (math.log1p(-P) if P < 1.0 else -math.inf)
    return 1.0 - math.exp(log_fail)


def _verify(prob: _Problem, Hn: np.ndarray, inl_p: np.ndarray, inl_l: np.ndarray, n_per_solver: np.ndarray,
            min_inliers: int, tol_px: float, allow_reflection: bool, searched_out: bool) -> Tuple[str, int]:
    """Rules 2-5 of :func:`estimate_homography`'s success rule. Returns ``(reason, required)``,
    ``reason == ""`` when ``Hn`` (normalised coordinates) passes. ``searched_out``: the search stopped at
    ``max_iters`` (or its convergence is unknown), which enables rule 4."""
    n = int(inl_p.sum()) + int(inl_l.sum())
    n_hyp = int(np.sum(n_per_solver))
    tau_px = math.sqrt(prob.thr2) / prob.s1
    lam = _chance_inliers(prob, tau_px)
    extra = _required_extra(lam, n_hyp, prob.N + prob.Mv)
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
        conf = _found_confidence(prob, inl_p, inl_l, n_per_solver)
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


def _opencv_magsac(p0: np.ndarray, p1: np.ndarray, prob: _Problem, threshold: float, max_iters: int,
                   confidence: float, seed: int) -> Optional[np.ndarray]:
    """``cv2.findHomography`` with the USAC_MAGSAC preset (OpenCV's ``setParameters``: uniform sampling,
    MAGSAC++ score, sigma-consensus LO with 75-point samples and 15 iterations), through ``UsacParams``
    so that ``seed`` sets the generator state. Returns ``Hn`` in ``prob``'s normalised coordinates."""
    import cv2

    params = cv2.UsacParams()
    params.threshold = float(threshold)
    params.confidence = float(confidence)
    params.maxIterations = int(max_iters)
    params.sampler = cv2.SAMPLING_UNIFORM
    params.score = cv2.SCORE_METHOD_MAGSAC
    params.loMethod = cv2.LOCAL_OPTIM_SIGMA
    params.loSampleSize = 75
    params.loIterations = 15
    params.isParallel = False
    params.randomGeneratorState = int(seed) % (2 ** 31)
    try:
        H, _ = cv2.findHomography(np.ascontiguousarray(p0), np.ascontiguousarray(p1), params)
    except cv2.error:
        return None
    if H is None or H.shape != (3, 3) or not np.isfinite(H).all():
        return None
    Hn = prob.T1 @ H @ np.linalg.inv(prob.T0)
    Hn = Hn / np.linalg.norm(Hn)
    return None if homography_is_degenerate(Hn) else Hn


def _local_optimisation(prob: _Problem, Hn: np.ndarray, cost: float, steps: int) -> Tuple[np.ndarray, float]:
    """LO-MSAC (Lebeda et al. 2012; docs/reference.md §4 "Options"): iterated least squares on the inliers
    of both types, squared threshold ``sqrt(2) tau^2`` shrinking linearly to ``tau^2`` at the 4th step."""
    best_H, best_c = Hn, cost
    H = Hn
    prev = None
    for k in range(steps):
        factor = _SQRT2 - k * (_SQRT2 - 1.0) / 3.0 if k < 4 else 1.0
        inl_p, inl_l = prob.inliers(H, prob.thr2 * factor)
        key = (inl_p.tobytes(), inl_l.tobytes())
        if k >= 4 and key == prev:
            break
        prev = key
        Hl = prob.lsq(inl_p, inl_l)
        if Hl is None:
            break
        c = float(prob.cost(Hl[None])[0])
        if c < best_c:
            best_H, best_c = Hl, c
        H = Hl
    return best_H, best_c
