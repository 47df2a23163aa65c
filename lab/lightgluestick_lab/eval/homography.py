"""``lightgluestick eval homography``: point and line matching on a homography dataset.

Protocol of :func:`evaluate_homography` (detections shared by every method: :mod:`.protocol`)
-------------------------------------------------------------------------------------------
* Ground truth from the homography (docs/reference.md §2.1, §2.2): points on all wireframe nodes
  (junctions included, §3.2), lines on the detected segments (``orig_lines``, the segments that are
  reported to users and passed to RANSAC, §4).
* ``line_matching_benchmark`` has real, manually checked line correspondences on its *own*
  segments. To use them as they are, the methods run on the benchmark's segments (LSD, or EDLines
  for leuven/ubc, see :func:`lightgluestick_lab.eval.datasets.line_matching_benchmark`) instead of our
  detector's: the wireframe is built from those segments (the ``max_given_lines`` longest, default
  1000; a dropped segment cannot be matched but still counts in the recall denominator). A
  predicted line match (i, j) is correct when i and j lie in one GT group; the number of positives
  is the benchmark's own count (``sum(min(|left|, |right|))``). Point metrics and RANSAC use the
  pairs that ship a homography.
* Metrics, pooled over the dataset (§3.2): precision = TP / predicted (predictions on IGNORE
  (-2) entries dropped), recall = TP / #positives, AP (VOC all-points, ranking by match score).
  Point positives are counted on all nodes, junctions included, so the points-only
  ``"lightglue"`` baseline (which never matches junctions) loses their share of recall; the
  keypoint metrics (``"keypoints"``, table column ``kp AP``) compare every point matcher on the
  keypoints alone (GT among keypoints; a keypoint matched to a junction is a wrong match).
  Homography from point matches, line matches and both (:func:`lightgluestick.geometry.estimate_homography`,
  seeded) → mean corner error in image 0's frame (§3.1), AUC at 1/3/5 px (failures = inf).
  Matcher time: median ms per pair of the matching call alone (CUDA synchronised).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .datasets import DATASETS, EvalPair, LineGT
from .metrics import APAccumulator
from .protocol import (
    AUC_THRESHOLDS,
    DEFAULT_METHODS,
    LINE_METHODS,
    POINT_METHODS,
    RANSAC_KINDS,
    EvalImage,
    EvalUsageError,
    add_pipeline_arguments,
    add_scored_matches,
    auc_percent,
    build_methods,
    build_pipeline,
    check_methods,
    extract_image,
    load_pairs,
    pipeline_config,
    pipeline_kwargs,
    ransac_homography,
    scaled_h,
    summarise,
    to_numpy,
)
from .report import format_markdown, save_results


# ----------------------------------------------------------------------------- ground truth
def keypoint_only(pred_matches0: np.ndarray, gt_kp: np.ndarray, j0: int, j1: int) -> tuple[np.ndarray, np.ndarray]:
    """Node-level predictions ``[J0 + K0]`` restricted to keypoint rows, in keypoint indices of image 1.

    A keypoint predicted to match a junction of image 1 stays a prediction, and a wrong one (an index
    no GT label equals): the keypoint-only metric never rewards a match outside the keypoints.
    Returns ``(pred [K0], gt [K0])`` with ``gt_kp`` the GT computed on the keypoints alone.
    """
    p = np.asarray(pred_matches0, np.int64)[j0:]
    gt = np.asarray(gt_kp, np.int64)
    if gt.shape != p.shape:
        raise ValueError(f"keypoint GT has {gt.shape[0]} rows, the predictions {p.shape[0]} keypoint rows")
    wrong = np.iinfo(np.int64).max  # a predicted match that no GT label equals
    return np.where(p >= j1, p - j1, np.where(p >= 0, wrong, -1)), gt


def keypoint_rows_junction_gt(pred_matches0: np.ndarray, gt_kp: np.ndarray, gt_all: np.ndarray, j0: int,
                              j1: int) -> tuple[np.ndarray, np.ndarray]:
    """Keypoint rows judged with junction targets allowed (the suite's **kp+j** count).

    The wireframe drops every keypoint closer than the merge radius to a line endpoint (GlueStick's
    rule, :mod:`lightgluestick.lines.wireframe`), so the true partner of a keypoint of image 0 is often
    a junction of image 1. Here a keypoint row's match to a **keypoint** is judged by the GT among the
    keypoints (as :func:`keypoint_only`), and a match to a **junction** by the GT on all nodes: it is
    correct when that junction is the row's mutual-nearest partner within 3 px, ignored when the row is
    ignored there (§2.1). A matcher that never returns junctions (LightGlue on the keypoints) gets
    exactly the :func:`keypoint_only` counts.

    Args:
        pred_matches0: ``[J0 + K0]`` node index of image 1 per node of image 0, -1 unmatched.
        gt_kp: ``[K0]`` GT among the keypoints (keypoint indices of image 1), -1 / -2.
        gt_all: ``[J0 + K0]`` GT on all nodes (node indices of image 1), -1 / -2.
        j0, j1: junction counts (junctions come first among the nodes).

    Returns:
        ``(pred [K0], label [K0])`` in node indices of image 1, for :func:`~lightgluestick_lab.eval.suite.match_counts`.
    """
    p = np.asarray(pred_matches0, np.int64)[j0:]
    gk = np.asarray(gt_kp, np.int64)
    ga = np.asarray(gt_all, np.int64)[j0:]
    if gk.shape != p.shape or ga.shape != p.shape:
        raise ValueError(f"GT rows ({gk.shape[0]} keypoint, {ga.shape[0]} all-node) differ from the "
                         f"{p.shape[0]} keypoint prediction rows")
    kp_label = np.where(gk >= 0, gk + j1, gk)
    to_junction = (p >= 0) & (p < j1)
    return p, np.where(to_junction, ga, kp_label)


def gt_homography(im0: EvalImage, im1: EvalImage, H: np.ndarray):
    """GT labels under ``H`` (between the two wireframe frames): ``(points [J0 + K0], keypoints [K0],
    lines [L0] or None)``, -1 unmatched, -2 ignore (docs/reference.md §2.1, §2.2)."""
    from ..gt import gt_line_matches_homography, gt_point_matches_homography

    Ht = torch.as_tensor(H, dtype=torch.float64)[None]
    n0, n1 = im0.wf.nodes.detach().cpu().double()[None], im1.wf.nodes.detach().cpu().double()[None]
    pts = gt_point_matches_homography(n0, n1, Ht)["matches0"][0].numpy()
    j0, j1 = im0.wf.num_junctions, im1.wf.num_junctions
    kps = gt_point_matches_homography(n0[:, j0:], n1[:, j1:], Ht)["matches0"][0].numpy()
    lines = None
    if im0.wf.num_lines and im1.wf.num_lines:
        l0 = im0.wf.orig_lines.detach().cpu().double()[None]
        l1 = im1.wf.orig_lines.detach().cpu().double()[None]
        lines = gt_line_matches_homography(l0, l1, Ht, im0.wf.image_size, im1.wf.image_size)["line_matches0"][0].numpy()
    return pts, kps, lines


# ----------------------------------------------------------------------------- homography evaluation
def evaluate_homography(
    dataset: str | Sequence[EvalPair] = "oxford_affine",
    root: str | Path | None = None,
    methods: str | Sequence[str] = DEFAULT_METHODS,
    out: str | Path | None = None,
    pipeline_kwargs: dict[str, Any] | None = None,
    seed: int = 0,
    progress: bool = True,
    ransac_threshold: float = 2.0,
    max_pairs: int | None = None,
    dataset_kwargs: dict[str, Any] | None = None,
    baseline_kwargs: dict[str, dict[str, Any]] | None = None,
    max_given_lines: int | None = 1000,
    pipeline: Any = None,
) -> dict[str, Any]:
    """Evaluate matchers on a homography dataset (protocol in the module docstring).

    Args:
        dataset: a name of :data:`~lightgluestick_lab.eval.datasets.DATASETS` or a list of :class:`EvalPair`.
        root: dataset folder (default: ``<data_root>/<name>``).
        methods: names of :data:`METHODS` (or a comma-separated string).
        out: folder for ``results.json``, ``table.md`` and the precision–recall plots (None: no files).
        pipeline_kwargs: :class:`~lightgluestick.pipeline.Pipeline` options (``max_keypoints``,
            ``max_lines``, ``weights``, ``device``, ...). Ignored when ``pipeline`` is given.
        seed: RANSAC seed (pair k uses ``seed + k``); also the seed of ``synthetic_homography``
            unless ``dataset_kwargs`` sets one.
        ransac_threshold: inlier threshold in px.
        max_pairs: evaluate the first ``max_pairs`` pairs only.
        dataset_kwargs: passed to the loader (e.g. ``{"detector": "ed"}``, ``{"n_pairs": 50}``).
        baseline_kwargs: per-baseline constructor options, e.g. ``{"nn": {"ratio": 0.9}}``.
        max_given_lines: line_matching_benchmark only: the longest segments kept.
        pipeline: an existing pipeline to reuse.

    Returns:
        ``{"dataset", "num_pairs", "methods": {name: {"points": {...}, "lines": {...}, "auc": {...},
        "ms": float}}, "per_pair": [...], "config": {...}, "markdown": str}``; P/R/AP in percent, AUC
        in percent at ``AUC_THRESHOLDS`` px.
    """
    methods = check_methods(methods)
    if not (isinstance(ransac_threshold, (int, float)) and ransac_threshold > 0):
        raise EvalUsageError(f"ransac_threshold must be positive, got {ransac_threshold!r}")
    if dataset == "synthetic_homography":
        dataset_kwargs = {"seed": seed, **(dataset_kwargs or {})}  # the same seed draws the same pairs
    name, pairs = load_pairs(dataset, root, dataset_kwargs, max_pairs)
    if not any(p.H_0to1 is not None or p.gt_line_matches is not None for p in pairs):
        raise EvalUsageError(f"dataset {name!r} has neither homographies nor line ground truth")
    pipe = pipeline if pipeline is not None else build_pipeline(pipeline_kwargs)
    fns = build_methods(methods, pipe, baseline_kwargs)
    pools = {m: {"points": APAccumulator(), "keypoints": APAccumulator(), "lines": APAccumulator()} for m in methods}
    errors = {m: {k: [] for k in RANSAC_KINDS} for m in methods}
    times = {m: [] for m in methods}
    per_pair: list[dict[str, Any]] = []
    warnings: list[str] = []

    from tqdm.auto import tqdm

    for k, pair in enumerate(tqdm(pairs, desc=f"eval {name}", disable=not progress)):
        given = pair.gt_line_matches
        src0, src1 = pair.images()
        im0 = extract_image(pipe, src0, given.segments0 if given is not None else None, max_given_lines)
        im1 = extract_image(pipe, src1, given.segments1 if given is not None else None, max_given_lines)
        H = None if pair.H_0to1 is None else scaled_h(pair.H_0to1, im0.scale, im1.scale)
        gt_pts = gt_kps = gt_lines = None
        if H is not None:
            gt_pts, gt_kps, gt_lines = gt_homography(im0, im1, H)
        from lightgluestick.types import pair_inputs

        data = pair_inputs(im0.wf, im1.wf)
        data["orig_lines0"], data["orig_lines1"] = im0.wf.orig_lines[None], im1.wf.orig_lines[None]
        row: dict[str, Any] = {"name": pair.name, "nodes": (im0.wf.num_nodes, im1.wf.num_nodes),
                               "lines": (im0.wf.num_lines, im1.wf.num_lines)}
        for m, fn in fns.items():
            res, ms = fn(data, im0, im1)
            times[m].append(ms)
            entry: dict[str, Any] = {"ms": ms}
            if m in POINT_METHODS and gt_pts is not None:
                m0, s0 = to_numpy(res["matches0"][0]), to_numpy(res["matching_scores0"][0])
                pools[m]["points"].add(m0, s0, gt_pts)
                pk, gk = keypoint_only(m0, gt_kps, im0.wf.num_junctions, im1.wf.num_junctions)
                pools[m]["keypoints"].add(pk, s0[im0.wf.num_junctions:], gk)
            if m in LINE_METHODS and (given is not None or gt_lines is not None):
                if "line_matches0" in res:
                    lm, ls = to_numpy(res["line_matches0"][0]), to_numpy(res["line_matching_scores0"][0])
                else:  # no line output (e.g. no lines in one image): no predictions, positives still count
                    lm, ls = -np.ones(im0.wf.num_lines, np.int64), np.zeros(im0.wf.num_lines)
                if given is not None:
                    _add_benchmark_lines(pools[m]["lines"], lm, ls, im0, im1, given)
                elif gt_lines is not None:
                    pools[m]["lines"].add(lm, ls, gt_lines)
            if H is not None:
                for kind in RANSAC_KINDS:
                    if (kind != "lines" and m not in POINT_METHODS) or (kind != "points" and m not in LINE_METHODS):
                        continue
                    from lightgluestick.geometry.homography import corner_error

                    Hest, info = ransac_homography(kind, res, im0, im1, ransac_threshold, seed + k)
                    if "error" in info:
                        warnings.append(f"{pair.name} {m} {kind}: RANSAC raised {info['error']}")
                    err = corner_error(None if Hest is None else np.asarray(Hest, np.float64), H, im0.wf.image_size)
                    errors[m][kind].append(err)
                    entry[f"err_{kind}"] = err
            row[m] = entry
        per_pair.append(row)

    results: dict[str, Any] = {"dataset": name, "num_pairs": len(pairs), "methods": {}, "per_pair": per_pair,
                               "warnings": warnings,
                               "config": {"methods": list(methods), "seed": seed, "ransac_threshold": ransac_threshold,
                                          "max_given_lines": max_given_lines,
                                          "pipeline": pipeline_config(pipe, pipeline_kwargs)}}
    for m in methods:
        r: dict[str, Any] = {"ms": float(np.median(times[m])) if times[m] else float("nan")}
        if m in POINT_METHODS and pools[m]["points"].num_pos:
            r["points"] = summarise(pools[m]["points"])
        if m in POINT_METHODS and pools[m]["keypoints"].num_pos:
            r["keypoints"] = summarise(pools[m]["keypoints"])
        if m in LINE_METHODS and pools[m]["lines"].num_pos:
            r["lines"] = summarise(pools[m]["lines"])
        r["auc"] = {kind: auc_percent(errors[m][kind], AUC_THRESHOLDS) for kind in RANSAC_KINDS if errors[m][kind]}
        r["median_error"] = {kind: float(np.median(errors[m][kind])) for kind in RANSAC_KINDS if errors[m][kind]}
        results["methods"][m] = r
    results["markdown"] = format_markdown(results)
    if out is not None:
        save_results(results, pools, Path(out))
    return results


def _add_benchmark_lines(pool: APAccumulator, lm: np.ndarray, ls: np.ndarray, im0: EvalImage, im1: EvalImage, gt: LineGT) -> None:
    """Line predictions against the benchmark's real GT groups (indices mapped to its segment rows)."""
    i = np.flatnonzero(lm >= 0)
    pairs = np.stack([im0.bench_index[i], im1.bench_index[lm[i]]], 1) if len(i) else np.zeros((0, 2), np.int64)
    add_scored_matches(pool, ls[i], gt.is_correct(pairs), gt.num_gt)



# ----------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick eval homography`` (defaults: :func:`evaluate_homography`'s and
    :class:`~lightgluestick.frontend.FrontendConfig`'s)."""
    from .protocol import METHODS, default_of

    d = {k: default_of(evaluate_homography, k) for k in ("dataset", "seed", "ransac_threshold", "max_pairs")}
    p.add_argument("--dataset", default=d["dataset"], help=f"one of {', '.join(sorted(DATASETS))}")
    p.add_argument("--root", default=None, help="dataset folder (None: <data root>/<dataset>)")
    p.add_argument("--methods", default=",".join(default_of(evaluate_homography, "methods")),
                   help=f"comma-separated, among {','.join(METHODS)}")
    p.add_argument("--out", default=None, help="folder for results.json, table.md and plots (None: no files)")
    add_pipeline_arguments(p)
    p.add_argument("--seed", type=int, default=d["seed"], help="RANSAC seed (pair k uses seed + k)")
    p.add_argument("--ransac-threshold", type=float, default=d["ransac_threshold"], help="RANSAC inlier threshold, px")
    p.add_argument("--max-pairs", type=int, default=d["max_pairs"], help="the first N pairs only (None: all)")
    p.add_argument("--n-pairs", type=int, default=None, help="synthetic_homography: number of pairs (None: the loader's)")
    p.add_argument("--detector", default=None, help="line_matching_benchmark: auto, lsd or ed (None: the loader's)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """``lightgluestick eval homography``: the table on stdout, files in ``--out``; bad input raises
    :class:`EvalUsageError` (a ValueError)."""
    dkw: dict[str, Any] = {}
    if args.n_pairs is not None:
        dkw["n_pairs"] = args.n_pairs
    if args.detector is not None:
        dkw["detector"] = args.detector
    if args.dataset not in DATASETS:
        raise EvalUsageError(f"unknown dataset {args.dataset!r}; choose one of {', '.join(sorted(DATASETS))}")
    res = evaluate_homography(args.dataset, root=args.root, methods=args.methods, out=args.out,
                              pipeline_kwargs=pipeline_kwargs(args), seed=args.seed, progress=not args.no_progress,
                              ransac_threshold=args.ransac_threshold, max_pairs=args.max_pairs, dataset_kwargs=dkw)
    print(res["markdown"])
    if args.out is not None:
        print(f"wrote {Path(args.out) / 'results.json'}", file=sys.stderr)
    return 0


__all__ = ["evaluate_homography", "gt_homography", "keypoint_only", "keypoint_rows_junction_gt", "add_arguments", "run"]
