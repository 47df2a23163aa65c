"""``python -m lightgluestick_lab.bench ransac``: hybrid RANSAC speed and accuracy vs OpenCV USAC_MAGSAC and vs
the least-squares bound.

Synthetic problems (seeded): a random homography of a 640 x 480 image, ``--points`` point matches and
``--lines`` segment matches, ``--outliers`` of each replaced by random matches, Gaussian noise of
``--noise`` px on image-1 coordinates (and ``--noise0`` px on image-0 coordinates, default 0), inlier
segments of image 1 shortened/extended along the line by up to ``--slide`` (20 %) of their length at
each end, or (``--partial LO,HI``) random pieces covering LO..HI of the mapped segment. Per problem,
in the same loop (interleaved, so every method sees the same machine load), for each input (points +
lines, points only, lines only):

* **oracle**: a least-squares fit on the *true* inliers, started at the true H, of the
  maximum-likelihood residuals (point transfer error; distances of the image-1 endpoints to the
  image-0 line mapped by H), solved by ``scipy.optimize.least_squares`` with a finite-difference
  Jacobian (independent of :mod:`lightgluestick.geometry.ransac`). It is what the data allow, the bound
  a robust estimator can at best reach;
* ``estimate_homography`` (``solver="hybrid"``, the default), and on points also ``solver="opencv"``;
* ``cv2.findHomography(..., cv2.USAC_MAGSAC)`` called directly on the points, with the iteration
  budget and confidence of ``estimate_homography`` (10 000, 0.9999; the time reference).

Prints a markdown table: median / 90th-percentile wall time, median and max corner error
(docs/reference.md §3.1) over the successful calls, failures (H None; every method here *should*
succeed), the median corner error as a ratio to the oracle's median on the same input and the median
over problems of the per-problem ratio (less noisy; a failure counts as an infinite ratio), and the
time ratio to the direct OpenCV call.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch
from scipy.optimize import least_squares

from lightgluestick.geometry import corner_error, estimate_homography

W, HH = 640, 480


def _random_h(rng):
    src = np.array([[0, 0], [W, 0], [W, HH], [0, HH]], np.float32)
    dst = (src + rng.uniform(-80, 80, (4, 2))).astype(np.float32)
    return cv2.getPerspectiveTransform(src, dst).astype(np.float64)


def _apply(H, x):
    q = np.concatenate([x, np.ones(x.shape[:-1] + (1,))], -1) @ H.T
    return q[..., :2] / q[..., 2:]


def _segments(rng, m):
    c = rng.uniform([50, 50], [W - 50, HH - 50], (m, 2))
    a = rng.uniform(0, np.pi, m)
    half = rng.uniform(15, 75, m)[:, None]
    d = np.stack([np.cos(a), np.sin(a)], 1) * half
    return np.stack([c - d, c + d], 1)


def make_problem(rng, n_points, n_lines, outliers, noise, noise0=0.0, slide=0.2, with_masks=False, partial=None):
    """One synthetic problem: ``(H, p0, p1, l0, l1)``, with ``(point_inliers, line_inliers)`` appended
    when ``with_masks``. The outliers are the first ``round(outliers * n)`` matches of each type.
    ``partial = (lo, hi)``: every inlier segment of image 1 is instead a random piece of the mapped
    segment covering a share in ``[lo, hi]`` of it (partial detection; same endpoint noise). The defaults
    (``noise0 = 0``, ``slide = 0.2``, no ``partial``) draw no extra random numbers, so a seed gives the same
    problems with and without those options' code paths."""
    H = _random_h(rng)
    p0 = rng.uniform([0, 0], [W, HH], (n_points, 2))
    p1 = _apply(H, p0) + rng.normal(0, noise, p0.shape)
    kp = int(round(outliers * n_points))
    p1[:kp] = rng.uniform([0, 0], [W, HH], (kp, 2))
    l0 = _segments(rng, n_lines)
    l1 = _apply(H, l0)
    s = rng.uniform(-slide, slide, (n_lines, 2, 1))
    dv = l1[:, 1] - l1[:, 0]
    l1 = np.stack([l1[:, 0] + s[:, 0] * dv, l1[:, 1] + s[:, 1] * dv], 1) + rng.normal(0, noise, l1.shape)
    kl = int(round(outliers * n_lines))
    l1[:kl] = _segments(rng, kl)
    if partial is not None:  # drawn after the earlier draws, like noise0
        m = _apply(H, l0)
        f = rng.uniform(partial[0], partial[1], n_lines)
        a = rng.uniform(0, 1 - f)
        d = m[:, 1] - m[:, 0]
        piece = np.stack([m[:, 0] + a[:, None] * d, m[:, 0] + (a + f)[:, None] * d], 1)
        piece = piece + rng.normal(0, noise, piece.shape)
        l1 = np.where((np.arange(n_lines) >= kl)[:, None, None], piece, l1)
    if noise0 > 0:  # drawn last so that noise0 = 0 draws exactly the problems of the other options alone
        p0 = p0 + rng.normal(0, noise0, p0.shape)
        l0 = l0 + rng.normal(0, noise0, l0.shape)
    out = (H, p0, p1, l0, l1)
    if with_masks:
        out = out + (np.arange(n_points) >= kp, np.arange(n_lines) >= kl)
    return out


def _similarity(x):
    """Hartley normalisation ``T`` (centroid to 0, mean distance sqrt(2)) of ``x [K, 2]``."""
    c = x.mean(0)
    s = np.sqrt(2.0) / max(float(np.sqrt(((x - c) ** 2).sum(1)).mean()), 1e-12)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def least_squares_oracle(H_true, p0, p1, l0, l1):
    """Least-squares H on *known inlier* matches (``p [n, 2]``, ``l [m, 2, 2]``; either may be empty):
    minimises the point transfer errors and the distances of the image-1 endpoints of every segment to
    the line through its image-0 segment mapped by H (``H^-T l0``), both in pixels of image 1, from the
    true H (Levenberg-Marquardt, finite-difference Jacobian, Hartley-normalised coordinates). Returns
    ``[3, 3]`` with ``H[2, 2] = 1``."""
    p0, p1 = np.asarray(p0, float).reshape(-1, 2), np.asarray(p1, float).reshape(-1, 2)
    l0, l1 = np.asarray(l0, float).reshape(-1, 2, 2), np.asarray(l1, float).reshape(-1, 2, 2)
    T0 = _similarity(np.concatenate([p0, l0.reshape(-1, 2)]))
    T1 = _similarity(np.concatenate([p1, l1.reshape(-1, 2)]))
    q0, q1 = _apply(T0, p0), _apply(T1, p1)
    m0, m1 = _apply(T0, l0), _apply(T1, l1)
    a = np.concatenate([m0[:, 0], np.ones((len(m0), 1))], 1)
    b = np.concatenate([m0[:, 1], np.ones((len(m0), 1))], 1)
    lines0 = np.cross(a, b)  # [m, 3] image-0 lines (normalised coordinates)
    Hn0 = T1 @ H_true @ np.linalg.inv(T0)
    Hn0 = Hn0 / Hn0[2, 2]

    def fun(x):
        Hn = np.append(x, 1.0).reshape(3, 3)
        r = [(_apply(Hn, q0) - q1).reshape(-1)]
        if len(lines0):
            L = lines0 @ np.linalg.inv(Hn)  # rows (H^-T l)^T
            L = L / np.hypot(L[:, :1], L[:, 1:2])
            r.append((np.einsum("mek,mk->me", m1, L[:, :2]) + L[:, 2:]).reshape(-1))
        return np.concatenate(r)

    res = least_squares(fun, Hn0.reshape(9)[:8], method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12)
    H = np.linalg.inv(T1) @ np.append(res.x, 1.0).reshape(3, 3) @ T0
    return H / H[2, 2]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench ransac", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2, help="torch / OpenCV threads (default 2)")
    ap.add_argument("--repeats", type=int, default=25, help="problems (default 25)")
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--lines", type=int, default=300)
    ap.add_argument("--outliers", type=float, default=0.5)
    ap.add_argument("--noise", type=float, default=1.0, help="px, image-1 coordinates")
    ap.add_argument("--noise0", type=float, default=0.0, help="px, image-0 coordinates (default 0)")
    ap.add_argument("--slide", type=float, default=0.2,
                    help="image-1 endpoints slide along the line by up to this share of its length")
    ap.add_argument("--partial", type=str, default=None, metavar="LO,HI",
                    help="inlier image-1 segments are random pieces covering LO..HI of the segment "
                         "(e.g. 0.25,0.5; overrides --slide for them)")
    ap.add_argument("--threshold", type=float, default=2.0, help="inlier threshold px, all methods")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    partial = None
    if args.partial is not None:
        try:
            partial = tuple(float(v) for v in args.partial.split(","))
        except ValueError:
            partial = ()
        if len(partial) != 2 or not 0 < partial[0] <= partial[1] <= 1:
            ap.error(f"--partial must be LO,HI with 0 < LO <= HI <= 1, got {args.partial!r}")
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    thr = args.threshold

    def inputs(pr, kind):
        """(estimator inputs, oracle inputs) of one problem for one input kind."""
        H, p0, p1, l0, l1, pin, lin = pr
        if kind == "points only":
            return (p0, p1), (p0[pin], p1[pin], l0[:0], l1[:0])
        if kind == "lines only":
            return (None, None, l0, l1), (p0[:0], p1[:0], l0[lin], l1[lin])
        return (p0, p1, l0, l1), (p0[pin], p1[pin], l0[lin], l1[lin])

    def ours(**kw):
        return lambda pr, i, kind: estimate_homography(*inputs(pr, kind)[0], threshold=thr, seed=i, **kw)[0]

    def cv2_direct(pr, i, kind):
        p0, p1 = inputs(pr, kind)[0][:2]
        # the iteration budget and confidence of estimate_homography's defaults (like for like)
        return cv2.findHomography(p0, p1, cv2.USAC_MAGSAC, thr, maxIters=10000, confidence=0.9999)[0]

    def oracle(pr, i, kind):
        return least_squares_oracle(pr[0], *inputs(pr, kind)[1])

    # (row name, input kind, function (problem, seed, kind) -> H or None); each kind's oracle comes first
    methods = []
    kinds = [k for k, ok in (("points + lines", args.points + args.lines >= 4), ("points only", args.points >= 4),
                             ("lines only", args.lines >= 4)) if ok]
    for kind in kinds:
        methods.append(("oracle: least squares on the true inliers", kind, oracle))
        methods.append(("ours (hybrid)", kind, ours()))
        if kind == "points only":
            methods.append(('ours, solver="opencv"', kind, ours(solver="opencv")))
            methods.append(("cv2.findHomography USAC_MAGSAC", kind, cv2_direct))

    warm = make_problem(np.random.default_rng(12345), args.points, args.lines, args.outliers, args.noise,
                        args.noise0, args.slide, with_masks=True, partial=partial)
    for _, kind, f in methods:  # warm-up (imports, caches)
        f(warm, 0, kind)
    times = [[] for _ in methods]
    errs = [[] for _ in methods]
    rng = np.random.default_rng(args.seed)
    for i in range(args.repeats):
        pr = make_problem(rng, args.points, args.lines, args.outliers, args.noise, args.noise0, args.slide,
                          with_masks=True, partial=partial)
        for k, (_, kind, f) in enumerate(methods):  # interleaved: every method sees the same machine load
            t0 = time.perf_counter()
            H = f(pr, i, kind)
            times[k].append(1e3 * (time.perf_counter() - t0))
            errs[k].append(corner_error(H, pr[0], (W, HH)))

    segs = (f"image-1 segments are {partial[0]:.0%}-{partial[1]:.0%} pieces" if partial
            else f"slide {args.slide:.0%}")
    ref_k = next((k for k, m in enumerate(methods) if m[2] is cv2_direct), None)
    ref_t = float(np.median(times[ref_k])) if ref_k is not None else float("nan")
    print(f"RANSAC: {args.points} points + {args.lines} lines, {args.outliers:.0%} outliers, noise "
          f"{args.noise} px (image 0: {args.noise0} px), {segs}, threshold {thr} px, "
          f"{args.repeats} problems, {args.threads} threads, OpenCV {cv2.__version__}\n")
    print("| method | input | median ms | p90 ms | median corner err px | max corner err px | fails | "
          "err / oracle | per-problem err / oracle | time / cv2 |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    oracle_k = {}
    for k, (name, kind, f) in enumerate(methods):
        t, e = np.array(times[k]), np.array(errs[k])
        ok = np.isfinite(e)
        med = float(np.median(e[ok])) if ok.any() else float("inf")
        mx = float(e[ok].max()) if ok.any() else float("inf")
        if f is oracle:
            oracle_k[kind] = k
            ms = p90 = tr = "–"
        else:
            ms, p90 = f"{np.median(t):.1f}", f"{np.percentile(t, 90):.1f}"
            tr = f"{np.median(t) / ref_t:.1f}x" if np.isfinite(ref_t) else "–"
        eo = np.array(errs[oracle_k[kind]])
        # ratio of the medians, and the median over problems of err / oracle err (a failure counts inf)
        ratio = med / float(np.median(eo)) if np.median(eo) > 0 else float("nan")
        with np.errstate(divide="ignore", invalid="ignore"):
            per = float(np.median(e / np.maximum(eo, 1e-12)))
        print(f"| {name} | {kind} | {ms} | {p90} | {med:.3f} | {mx:.3f} | {int((~ok).sum())} | "
              f"{ratio:.2f} | {per:.2f} | {tr} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
