"""The hybrid LO-MSAC search: minimal samples of four solvers, sample checks, local optimisation.

The four minimal solvers (4 points, 3 points + 1 line, 1 point + 3 lines, 4 lines) share the 8 x 9
incidence DLT (:mod:`.homography`). **There is no 2-point + 2-line solver**, although the paper lists one
(docs/reference.md §4): a line through the lines' intersection adds no constraint beyond the first, so H
keeps a free parameter (``tests/geometry/test_homography.py`` checks the 2-D null space).

* sampling: points uniform, lines proportional to ``sqrt(length)`` in image 1, no repetition within a
  sample, zero-length segments never (§4 "Sampling");
* solver choice (Camposeco et al., CVPR 2018): solvers drawn proportionally to ``P_s``, the hypergeometric
  chance of an all-inlier sample given the best model's inlier counts (its own sample discounted), with
  10 % of each batch uniform over feasible solvers; stop once ``prod_s (1 - P_s)^{n_s} <= 1 - confidence``
  after at least ``min_iters`` hypotheses;
* sample checks: collinear points (``degeneracy_px``), the oriented constraint, concurrent lines, points
  on sample lines; after solving, rank, conditioning and finiteness of H;
* LO-MSAC à la Lebeda (§4 "Options"): on each new best model, iterated least squares on the inliers of
  both types, threshold shrinking from ``sqrt(2) tau^2`` to ``tau^2``; preemptive scoring on a subset;
* final non-linear refinement, kept only if the MSAC cost improves (§4 "Refinement"; ``refine_scale``).
"""

from __future__ import annotations

import math

import numpy as np

from .homography import homography_is_degenerate, solve_minimal_batched
from .problem import HomographyProblem

__all__ = ["SOLVERS", "SOLVER_NAMES", "hybrid_search", "local_optimisation", "sample_indices",
           "point_triples_ok", "points_off_lines", "line_triples_ok"]

#: minimal solvers as (number of points, number of lines)
SOLVERS: tuple[tuple[int, int], ...] = ((4, 0), (3, 1), (1, 3), (0, 4))
SOLVER_NAMES: tuple[str, ...] = ("4P", "3P1L", "1P3L", "4L")
_TRIPLES = {3: np.array([[0, 1, 2]]), 4: np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])}
_SQRT2 = math.sqrt(2.0)
#: share of each batch drawn uniformly over the feasible solvers. Without it a first model supported by
#: one type only (say points clustered in a corner, eps_lines = 0) gives every line solver probability 0
#: and the search never samples lines again.
_EXPLORE = 0.1


def sample_indices(rng: np.random.Generator, n: int, k: int, count: int,
            p: np.ndarray | None = None) -> np.ndarray:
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


def point_triples_ok(P0: np.ndarray, P1: np.ndarray, tol_px: float, oriented: bool) -> np.ndarray:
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


def points_off_lines(P0: np.ndarray, P1: np.ndarray, L0: np.ndarray, L1: np.ndarray, tol_px: float) -> np.ndarray:
    """Sample check for mixed samples: no point ``P [S, p, 2]`` within ``tol_px`` of a line ``L [S, l, 3]``
    (pixels, ``a^2 + b^2 = 1``) in either image (3P1L with the line through a point, or 1P3L with the point
    on a line, leave a ratio of H undetermined)."""
    ok = np.ones(P0.shape[0], bool)
    for P, L in ((P0, L0), (P1, L1)):
        d = np.abs(np.einsum("spk,slk->spl", P, L[..., :2]) + L[:, None, :, 2])
        ok &= (d > tol_px).all((1, 2))
    return ok


def line_triples_ok(U0: np.ndarray, U1: np.ndarray, tol: float) -> np.ndarray:
    """Sample check for lines ``U [S, k, 3]`` (unit 3-vectors, normalised coordinates), k in {3, 4}: no
    three lines (nearly) concurrent in either image (dual of collinear points), ``|det| > tol``."""
    tri = _TRIPLES[U0.shape[1]]
    ok = np.ones(U0.shape[0], bool)
    for U in (U0, U1):
        det = np.linalg.det(np.stack([U[:, tri[:, 0]], U[:, tri[:, 1]], U[:, tri[:, 2]]], -2))  # [S, T]
        ok &= (np.abs(det) > tol).all(1)
    return ok


def hybrid_search(prob: HomographyProblem, rng: np.random.Generator, info: dict, enabled: np.ndarray, tol_px: float, *,
                   max_iters: int, min_iters: int, confidence: float, batch_size: int, lo_iters: int,
                   preemptive: int, refine: bool, refine_scale: float) -> np.ndarray | None:
    """The hybrid LO-MSAC loop and the final refinement. Returns the best normalised ``Hn`` (or ``None``
    with ``info["reason"]`` set) and fills the search statistics of ``info``."""
    N = prob.N
    kp = np.array([s[0] for s in SOLVERS])
    kl = np.array([s[1] for s in SOLVERS])
    feasible = enabled & (kp <= N) & (kl <= prob.Mv)
    if not feasible.any():
        info["reason"] = (f"no feasible minimal solver ({N} points, {prob.Mv} usable lines, "
                          f"solvers {[n for n, e in zip(SOLVER_NAMES, enabled, strict=True) if e]})")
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
        for e, n, k in zip(eps, n_type, (kp, kl), strict=True):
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
                     for a, b, f in zip(kp, kl, feasible, strict=True) if f)
    use_subset = preemptive > 0 and prob.set_subset(rng, int(preemptive))
    B = int(min(batch_size, max_iters))
    while iters < max_iters:
        ps = np.where(feasible, success_probs(), 0.0)
        uni = feasible / feasible.sum()
        ps = uni if ps.sum() <= 0 else (1.0 - _EXPLORE) * ps / ps.sum() + _EXPLORE * uni
        ps = np.clip(ps, 0.0, None)
        ps = np.minimum(ps / ps.sum(), 1.0)
        counts = rng.multinomial(B, ps)
        A, ok, sid = _draw_samples(prob, rng, counts, tol_px)
        n_s += counts
        iters += B
        sid = sid[ok]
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
                    cand, cand_cost = local_optimisation(prob, cand, cand_cost, lo_iters)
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
    info["solver_counts"] = {n: int(c) for n, c in zip(SOLVER_NAMES, n_s, strict=True)}
    info["degenerate_samples"] = int(n_degen)
    info["lo_runs"] = int(lo_runs)
    if best_H is None:
        info["reason"] = f"every sample was degenerate ({iters} drawn)"
        return None

    if refine:
        best_H = _refined(prob, best_H, float(refine_scale), info)
    return best_H


def _draw_samples(prob: HomographyProblem, rng: np.random.Generator, counts: np.ndarray, tol_px: float):
    """Minimal samples of one batch, ``counts[s]`` for solver ``s``: their DLT rows ``A [S, 8, 9]``, the sample
    checks ``ok [S]`` (collinear points, concurrent lines, points on lines) and the solver of each ``[S]``."""
    N, p0, p1 = prob.N, prob.p0, prob.p1
    A_list, ok_list, sid_list = [], [], []
    for si in np.flatnonzero(counts):  # loop over the (<= 4) solvers of the batch
        c, (np_, nl) = int(counts[si]), SOLVERS[si]
        ip = sample_indices(rng, N, np_, c)
        il = prob.valid_lines[sample_indices(rng, prob.Mv, nl, c, prob.line_w)] if nl else np.zeros((c, 0), np.int64)
        A = np.concatenate([prob.rows[ip], prob.rows[N + il]], 1).reshape(c, 8, 9)
        ok = np.ones(c, bool)
        if np_ >= 3:
            ok &= point_triples_ok(p0[ip], p1[ip], tol_px, oriented=True)
        if nl >= 3:
            ok &= line_triples_ok(prob.lu0[il], prob.lu1[il], 1e-4)
        if np_ and nl:
            ok &= points_off_lines(p0[ip], p1[ip], prob.lpx0[il], prob.lpx1[il], tol_px)
        A_list.append(A)
        ok_list.append(ok)
        sid_list.append(np.full(c, si))
    return np.concatenate(A_list, 0), np.concatenate(ok_list, 0), np.concatenate(sid_list, 0)


def _refined(prob: HomographyProblem, best_H: np.ndarray, refine_scale: float, info: dict) -> np.ndarray:
    """The final refinement: LM on the inliers at ``refine_scale * tau``, re-selecting them up to 3 times; kept
    (``info["refined"]``) only if the MSAC cost at that threshold improves (``refine_scale = 1``: exactly HE's
    rule, docs/reference.md §4)."""
    t2r = prob.thr2 * refine_scale ** 2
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
        info["refined"] = True
        return H_cur
    return best_H


def local_optimisation(prob: HomographyProblem, Hn: np.ndarray, cost: float, steps: int) -> tuple[np.ndarray, float]:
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
