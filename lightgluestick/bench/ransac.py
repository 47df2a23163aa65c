"""``python -m lightgluestick.bench ransac``: hybrid RANSAC speed and accuracy vs OpenCV USAC_MAGSAC.

Synthetic problems (seeded): a random homography of a 640 x 480 image, ``--points`` point matches and
``--lines`` segment matches, ``--outliers`` of each replaced by random matches, Gaussian noise of
``--noise`` px on image-1 coordinates, inlier segments of image 1 shortened/extended along the line by up
to 20 % at each end. Per problem, in the same loop (interleaved): our :func:`estimate_homography` on
points + lines, ours on points only, ours on lines only, and ``cv2.findHomography(..., cv2.USAC_MAGSAC)`` on the points.
Prints a markdown table: median / 90th-percentile wall time, median corner error (reference_facts §3.1)
and the time ratio to OpenCV. (Ours on lines only is listed too; OpenCV has no line input.)
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch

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


def make_problem(rng, n_points, n_lines, outliers, noise):
    """One synthetic problem: ``(H, p0, p1, l0, l1)``."""
    H = _random_h(rng)
    p0 = rng.uniform([0, 0], [W, HH], (n_points, 2))
    p1 = _apply(H, p0) + rng.normal(0, noise, p0.shape)
    k = int(round(outliers * n_points))
    p1[:k] = rng.uniform([0, 0], [W, HH], (k, 2))
    l0 = _segments(rng, n_lines)
    l1 = _apply(H, l0)
    s = rng.uniform(-0.2, 0.2, (n_lines, 2, 1))
    dv = l1[:, 1] - l1[:, 0]
    l1 = np.stack([l1[:, 0] + s[:, 0] * dv, l1[:, 1] + s[:, 1] * dv], 1) + rng.normal(0, noise, l1.shape)
    k = int(round(outliers * n_lines))
    l1[:k] = _segments(rng, k)
    return H, p0, p1, l0, l1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lightgluestick.bench ransac", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2, help="torch / OpenCV threads (default 2)")
    ap.add_argument("--repeats", type=int, default=25, help="problems (default 25)")
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--lines", type=int, default=300)
    ap.add_argument("--outliers", type=float, default=0.5)
    ap.add_argument("--noise", type=float, default=1.0)
    ap.add_argument("--threshold", type=float, default=2.0, help="inlier threshold px, both methods")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)

    rng = np.random.default_rng(args.seed)
    methods = {
        "ours (points + lines)": lambda pr, i: estimate_homography(pr[1], pr[2], pr[3], pr[4],
                                                                   threshold=args.threshold, seed=i)[0],
        "ours (points only)": lambda pr, i: estimate_homography(pr[1], pr[2], threshold=args.threshold,
                                                                seed=i)[0],
        "ours (lines only)": lambda pr, i: estimate_homography(None, None, pr[3], pr[4], threshold=args.threshold,
                                                               seed=i)[0],
        "cv2 USAC_MAGSAC (points only)": lambda pr, i: cv2.findHomography(
            pr[1], pr[2], cv2.USAC_MAGSAC, args.threshold)[0],
    }
    warm = make_problem(np.random.default_rng(12345), args.points, args.lines, args.outliers, args.noise)
    for f in methods.values():  # warm-up (imports, caches)
        f(warm, 0)
    times = {k: [] for k in methods}
    errs = {k: [] for k in methods}
    for i in range(args.repeats):
        pr = make_problem(rng, args.points, args.lines, args.outliers, args.noise)
        for name, f in methods.items():  # interleaved: every method sees the same machine load
            t0 = time.perf_counter()
            H = f(pr, i)
            times[name].append(1e3 * (time.perf_counter() - t0))
            errs[name].append(corner_error(H, pr[0], (W, HH)))
    ref = float(np.median(times["cv2 USAC_MAGSAC (points only)"]))
    print(f"RANSAC: {args.points} points + {args.lines} lines, {args.outliers:.0%} outliers, noise "
          f"{args.noise} px, threshold {args.threshold} px, {args.repeats} problems, {args.threads} threads, "
          f"OpenCV {cv2.__version__}\n")
    print("| method | median ms | p90 ms | median corner err px | max corner err px | time / cv2 |")
    print("|---|---:|---:|---:|---:|---:|")
    for name in methods:
        t = np.array(times[name])
        e = np.array(errs[name])
        print(f"| {name} | {np.median(t):.1f} | {np.percentile(t, 90):.1f} | {np.median(e):.3f} | "
              f"{e.max():.3f} | {np.median(t) / ref:.1f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
