"""``lightgluestick eval pose``: relative pose through a homography.

:func:`evaluate_pose` (``scannet_sample``, the paper's "dominant plane" protocol): H from the
matches, :func:`lightgluestick.geometry.pose.pose_from_homography` on its inliers, pose error
``max(t_err, R_err)`` (docs/reference.md §3.3), AUC at 5/10/20°. Detections are shared by every
method (:mod:`.protocol`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .datasets import EvalPair
from .protocol import (
    DEFAULT_METHODS,
    LINE_METHODS,
    POINT_METHODS,
    POSE_THRESHOLDS,
    RANSAC_KINDS,
    EvalImage,
    EvalUsageError,
    add_pipeline_arguments,
    auc_percent,
    build_methods,
    build_pipeline,
    check_methods,
    extract_image,
    load_pairs,
    matched_indices,
    pipeline_config,
    pipeline_kwargs,
    ransac_homography,
    scale_matrix,
    to_numpy,
)
from .report import format_markdown, save_results


def evaluate_pose(
    dataset: str | Sequence[EvalPair] = "scannet_sample",
    root: str | Path | None = None,
    methods: str | Sequence[str] = DEFAULT_METHODS,
    out: str | Path | None = None,
    pipeline_kwargs: dict[str, Any] | None = None,
    seed: int = 0,
    progress: bool = True,
    ransac_threshold: float = 2.0,
    thresholds: Sequence[float] = POSE_THRESHOLDS,
    max_pairs: int | None = None,
    baseline_kwargs: dict[str, dict[str, Any]] | None = None,
    pipeline: Any = None,
) -> dict[str, Any]:
    """Relative pose through a homography ("dominant plane", paper's ScanNet table), AUC at ``thresholds``°.

    For each method and each of points / lines / points+lines: H by :func:`estimate_homography`,
    then :func:`~lightgluestick.geometry.pose.pose_from_homography` with the intrinsics (scaled to
    the pipeline's frame) on the inlier point matches (for lines only: the endpoints of the inlier
    segments of image 0 and their transfer by H). Pose error = ``max(t_err, R_err)`` (docs/reference.md §3.3);
    failures count as 180°.
    """
    from lightgluestick.geometry.pose import pose_from_homography, relative_pose_error

    methods = check_methods(methods)
    name, pairs = load_pairs(dataset, root, None, max_pairs)
    if any(p.K0 is None or p.K1 is None or p.T_0to1 is None for p in pairs):
        raise EvalUsageError(f"dataset {name!r} lacks intrinsics or relative poses (K0, K1, T_0to1)")
    pipe = pipeline if pipeline is not None else build_pipeline(pipeline_kwargs)
    fns = build_methods(methods, pipe, baseline_kwargs)
    errors = {m: {k: [] for k in RANSAC_KINDS} for m in methods}
    times = {m: [] for m in methods}
    per_pair: list[dict[str, Any]] = []
    warnings: list[str] = []
    from tqdm.auto import tqdm

    from lightgluestick.types import pair_inputs

    for k, pair in enumerate(tqdm(pairs, desc=f"pose {name}", disable=not progress)):
        src0, src1 = pair.images()
        im0, im1 = extract_image(pipe, src0), extract_image(pipe, src1)
        K0, K1 = scale_matrix(im0.scale) @ pair.K0, scale_matrix(im1.scale) @ pair.K1
        R_gt, t_gt = pair.T_0to1[:3, :3], pair.T_0to1[:3, 3]
        data = pair_inputs(im0.wf, im1.wf)
        data["orig_lines0"], data["orig_lines1"] = im0.wf.orig_lines[None], im1.wf.orig_lines[None]
        row: dict[str, Any] = {"name": pair.name}
        for m, fn in fns.items():
            res, ms = fn(data, im0, im1)
            times[m].append(ms)
            entry: dict[str, Any] = {"ms": ms}
            for kind in RANSAC_KINDS:
                if (kind != "lines" and m not in POINT_METHODS) or (kind != "points" and m not in LINE_METHODS):
                    continue
                Hest, info = ransac_homography(kind, res, im0, im1, ransac_threshold, seed + k)
                if "error" in info:
                    warnings.append(f"{pair.name} {m} {kind}: RANSAC raised {info['error']}")
                err = 180.0
                if Hest is not None:
                    Hn = np.asarray(Hest, np.float64)
                    q0, q1 = _pose_points(kind, res, info, im0, im1, Hn)
                    if len(q0):
                        try:
                            R, t, _ = pose_from_homography(Hn, K0, K1, q0, q1)
                            t_err, r_err = relative_pose_error(R, t, R_gt, t_gt)
                            err = float(max(t_err, r_err))
                        except ValueError:
                            err = 180.0
                errors[m][kind].append(err)
                entry[f"err_{kind}"] = err
            row[m] = entry
        per_pair.append(row)
    results: dict[str, Any] = {"task": "pose", "dataset": name, "num_pairs": len(pairs), "thresholds": list(thresholds),
                               "methods": {}, "per_pair": per_pair, "warnings": warnings,
                               "config": {"methods": list(methods), "seed": seed, "ransac_threshold": ransac_threshold,
                                          "pipeline": pipeline_config(pipe, pipeline_kwargs)}}
    for m in methods:
        results["methods"][m] = {
            "ms": float(np.median(times[m])),
            "auc": {kind: auc_percent(e, thresholds) for kind, e in errors[m].items() if e},
            "median_error": {kind: float(np.median(e)) for kind, e in errors[m].items() if e},
        }
    results["markdown"] = format_markdown(results)
    if out is not None:
        save_results(results, None, Path(out))
    return results


def _pose_points(kind, res, info, im0: EvalImage, im1: EvalImage, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inlier point matches for the cheirality test of the decomposition (endpoints + H for lines only)."""
    if kind != "lines":
        i, j = matched_indices(res["matches0"])
        inl = np.asarray(info.get("point_inliers", np.ones(len(i), bool)), bool)
        if len(i) and inl.shape == (len(i),) and inl.any():
            return to_numpy(im0.wf.nodes)[i][inl], to_numpy(im1.wf.nodes)[j][inl]
    i, _ = matched_indices(res["line_matches0"]) if "line_matches0" in res else (np.zeros(0, np.int64), None)
    inl = np.asarray(info.get("line_inliers", np.ones(len(i), bool)), bool)
    if not len(i) or inl.shape != (len(i),) or not inl.any():
        return np.zeros((0, 2)), np.zeros((0, 2))
    p0 = to_numpy(im0.wf.orig_lines)[i][inl].reshape(-1, 2).astype(np.float64)
    x = np.concatenate([p0, np.ones((len(p0), 1))], 1) @ H.T
    ok = np.abs(x[:, 2]) > 1e-12
    return p0[ok], x[ok, :2] / x[ok, 2:]



# ----------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick eval pose`` (defaults: :func:`evaluate_pose`'s and
    :class:`~lightgluestick.frontend.FrontendConfig`'s)."""
    from .protocol import METHODS, default_of

    d = {k: default_of(evaluate_pose, k) for k in ("dataset", "seed", "ransac_threshold", "max_pairs")}
    p.add_argument("--dataset", default=d["dataset"], help="a dataset with intrinsics and poses")
    p.add_argument("--root", default=None, help="dataset folder (None: <data root>/<dataset>)")
    p.add_argument("--methods", default=",".join(default_of(evaluate_pose, "methods")),
                   help=f"comma-separated, among {','.join(METHODS)}")
    p.add_argument("--out", default=None, help="folder for results.json and table.md (None: no files)")
    add_pipeline_arguments(p)
    p.add_argument("--seed", type=int, default=d["seed"], help="RANSAC seed (pair k uses seed + k)")
    p.add_argument("--ransac-threshold", type=float, default=d["ransac_threshold"], help="RANSAC inlier threshold, px")
    p.add_argument("--max-pairs", type=int, default=d["max_pairs"], help="the first N pairs only (None: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """``lightgluestick eval pose``: the table on stdout, files in ``--out``; bad input raises ValueError."""
    res = evaluate_pose(args.dataset, root=args.root, methods=args.methods, out=args.out,
                        pipeline_kwargs=pipeline_kwargs(args), seed=args.seed, progress=not args.no_progress,
                        ransac_threshold=args.ransac_threshold, max_pairs=args.max_pairs)
    print(res["markdown"])
    if args.out is not None:
        print(f"wrote {Path(args.out) / 'results.json'}", file=sys.stderr)
    return 0


__all__ = ["evaluate_pose", "add_arguments", "run"]
