"""One homography estimation problem: normalised data, batched residuals, MSAC cost and fits.

Residuals are measured in image 1 (pixels), both maximum-likelihood for Gaussian noise on the image-1
coordinates: a point's is the forward transfer error ``||x1 - H x0||``; a line's is ``sqrt(d1^2 + d2^2)``,
the distances of the two *image-1 endpoints* to the infinite image-0 line mapped by ``H`` (``cof(H) l0``;
the reference's scoring direction, docs/reference.md §4 "Residuals used for scoring"). It does not change
when the image-1 endpoints slide along the line (partial detections) and never extrapolates a line fitted
to two noisy endpoints. Both squared residuals are ``sigma^2 chi^2_2``, so one threshold ``tau`` is the
same test for points and lines (the reference uses ``(d1 + d2)^2``, stricter for lines by up to 2x). The
MSAC cost is ``sum_i min(r_i^2, tau^2)`` over points and lines with weights (1, 1) (§4 "MSAC score").

A batch of hypotheses is scored by two products, ``vec(H) [B, 9] x [9, 3N]`` for the points and
``vec(cof H) [B, 9] x [9, 4M]`` for the lines; no Python loop runs over correspondences or hypotheses.
The final refinement (:meth:`HomographyProblem.refine`) is Levenberg-Marquardt on the same residuals
with an analytic Jacobian (:func:`ml_residuals`, :func:`ml_jacobian`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from .homography import (
    homography_is_degenerate,
    incidence_rows,
    line_cofactor,
    line_through_segments,
    pair_normalizations,
)

__all__ = ["HomographyProblem", "ml_residuals", "ml_jacobian", "null_vector_normal"]


class HomographyProblem:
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
    def _scoring_matrices(self, dtype) -> tuple[np.ndarray, np.ndarray]:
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
    def _residuals2_from(Hn: np.ndarray, Sp: np.ndarray, Sl: np.ndarray, dtype) -> tuple[np.ndarray, np.ndarray]:
        B = Hn.shape[0]
        n, m = Sp.shape[1] // 3, Sl.shape[1] // 4
        rp, rl = np.zeros((B, 0), dtype), np.zeros((B, 0), dtype)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # stacked [B, 1, 9] @ [9, K] products: one small BLAS call per hypothesis, which BLAS does not
            # multi-thread (a single [B, 9] @ [9, K] GEMM is threaded and degrades badly on a busy machine)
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

    def residuals2(self, Hn: np.ndarray, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
        """Squared residuals (normalised units) of a batch ``Hn [B, 3, 3]``: ``([B, N], [B, M])``, point =
        squared transfer error ``||x1 - H x0||^2``, line = ``d1^2 + d2^2`` (image-1 endpoints to the mapped
        image-0 line). Both are ``sigma^2 chi^2_2`` for Gaussian noise of ``sigma`` per coordinate in
        image 1, so one threshold means the same for both. Undefined values (points sent to infinity,
        unusable lines) are ``nan`` (never inliers; ``np.fmin`` counts them as outliers)."""
        Sp, Sl = self._scoring_matrices(dtype)
        return self._residuals2_from(Hn, Sp, Sl, dtype)

    def cost(self, Hn: np.ndarray, dtype=np.float64, thr2: float | None = None) -> np.ndarray:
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

    def inliers(self, Hn: np.ndarray, thr2: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        rp, rl = self.residuals2(Hn[None])
        t = self.thr2 if thr2 is None else thr2
        return rp[0] < t, rl[0] < t

    # ------------------------------------------------------------------------------ least squares
    def lsq(self, inl_p: np.ndarray, inl_l: np.ndarray) -> np.ndarray | None:
        """Linear least squares (DLT) on the inliers of both types; ``None`` if degenerate."""
        rows = np.concatenate([self.rows[: self.N][inl_p], self.rows[self.N:][inl_l & self.line_ok]], 0)
        if rows.shape[0] < 4:
            return None
        H = null_vector_normal(rows.reshape(-1, 9))
        if H is None or homography_is_degenerate(H):
            return None
        return H

    def refine(self, Hn: np.ndarray, inl_p: np.ndarray, inl_l: np.ndarray) -> np.ndarray | None:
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
            return ml_residuals(full(x), x0p, x1p, L0, E1)

        def jac(x):
            return ml_jacobian(full(x), x0p, L0, E1)[:, free]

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
        if null_vector_normal(rows) is None:
            return True
        for pts, segs in ((self.p0, self.l0), (self.p1, self.l1)):
            x = np.concatenate([pts[inl_p], segs[inl_l].reshape(-1, 2)], 0)
            x = x - x.mean(0)
            # RMS distance to the best-fitting line
            spread = np.linalg.svd(x, compute_uv=False)[-1] / math.sqrt(len(x))
            if spread < tol_px:
                return True
        return False


def ml_residuals(H: np.ndarray, x0: np.ndarray, x1: np.ndarray, L0: np.ndarray, E1: np.ndarray) -> np.ndarray:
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


def ml_jacobian(H: np.ndarray, x0: np.ndarray, L0: np.ndarray, E1: np.ndarray) -> np.ndarray:
    """``[2n + 2m, 9]`` Jacobian of :func:`ml_residuals` with respect to row-major ``vec(H)``."""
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


def null_vector_normal(A: np.ndarray, rank_tol: float = 1e-6) -> np.ndarray | None:
    """Least-squares null vector of a tall ``A [R, 9]`` through the 9 x 9 normal matrix (well conditioned
    in Hartley-normalised coordinates, and cheaper than a thin SVD of a few thousand rows). ``None`` when
    the system is rank-deficient: second-smallest singular value < ``rank_tol`` x largest (squared, this
    stays above the ~1e-16 relative round-off of the eigenvalues)."""
    if A.shape[0] < 8 or not np.isfinite(A).all():
        return None
    w, V = np.linalg.eigh(A.T @ A)  # ascending eigenvalues = squared singular values
    if not w[1] > (rank_tol ** 2) * w[-1]:
        return None
    return V[:, 0].reshape(3, 3)
