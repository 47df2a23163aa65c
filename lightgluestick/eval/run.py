"""The evaluation commands (layer 5): ``lightgluestick eval homography`` and ``lightgluestick eval pose``.

Protocol of :func:`evaluate_homography`
---------------------------------------
* Every image is processed once by one :class:`~lightgluestick.pipeline.Pipeline` (keypoints, LSD
  segments, wireframe), so **every method sees identical detections**; the methods differ only in
  the matching step (``"ours"`` = the pipeline's LightGlueStick, the baselines of
  :mod:`lightgluestick.matching.baselines`).
* Ground truth from the homography (reference_facts §2.1, §2.2): points on all wireframe nodes
  (junctions included, §3.2), lines on the detected segments (``orig_lines``, the segments that are
  reported to users and passed to RANSAC, §4).
* ``line_matching_benchmark`` has real, manually checked line correspondences on its *own*
  segments. To use them as they are, the methods run on the benchmark's segments (LSD, or EDLines
  for leuven/ubc, see :func:`lightgluestick.eval.datasets.line_matching_benchmark`) instead of our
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

:func:`evaluate_pose` (``scannet_sample``, the paper's "dominant plane" protocol): H from the
matches, :func:`lightgluestick.geometry.pose.pose_from_homography` on its inliers, pose error
``max(t_err, R_err)`` (§3.3), AUC at 5/10/20°.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from .datasets import DATASETS, DatasetNotFoundError, EvalPair, LineGT, load_dataset
from .metrics import APAccumulator, error_auc

METHODS = ("ours", "lg-endpoints", "lightglue", "nn", "lbd")
DEFAULT_METHODS = ("ours", "lg-endpoints", "nn", "lbd")
POINT_METHODS = frozenset({"ours", "lg-endpoints", "lightglue", "nn"})
LINE_METHODS = frozenset({"ours", "lg-endpoints", "nn", "lbd"})
RANSAC_KINDS = ("points", "lines", "points+lines")
HOMOGRAPHY_DATASETS = ("oxford_affine", "hpatches", "hpatches_illum_240x320", "evd", "line_matching_benchmark",
                       "synthetic_homography")


class EvalUsageError(ValueError):
    """Bad evaluation arguments (unknown dataset/method, missing root): exit code 2 in the CLI."""


# ----------------------------------------------------------------------------- pooled match statistics
def add_scored_matches(acc: APAccumulator, scores: np.ndarray, correct: np.ndarray, num_pos: int) -> None:
    """Add predictions already judged correct/incorrect (``[M]`` scores and bools) and a positive count.

    For ground truth that is not one label per row (line_matching_benchmark's many-to-many groups),
    expressed in :class:`APAccumulator`'s label form: prediction k is row k with label ``k`` (correct)
    or ``-1`` (wrong), and ``num_pos - #correct`` extra rows hold an unpredicted positive. With
    one-to-one predictions ``#correct <= num_pos`` (each GT group of sizes a, b admits at most
    ``min(a, b)`` one-to-one correct pairs).
    """
    correct = np.asarray(correct, bool).reshape(-1)
    scores = np.asarray(scores, np.float64).reshape(-1)
    m = len(correct)
    extra = max(int(num_pos) - int(correct.sum()), 0)
    pred = np.concatenate([np.arange(m), -np.ones(extra, np.int64)]).astype(np.int64)
    gt = np.concatenate([np.where(correct, np.arange(m), -1), np.zeros(extra, np.int64)]).astype(np.int64)
    acc.add(pred, np.concatenate([scores, np.zeros(extra)]), gt)


def _summary(acc: APAccumulator) -> Dict[str, float]:
    r = acc.compute()
    return {"precision": r["precision"], "recall": r["recall"], "ap": r["ap"],
            "num_predicted": r["num_pred"], "num_correct": r["num_tp"], "num_positives": r["num_pos"]}


def _auc_percent(errors: Sequence[float], thresholds: Sequence[float]) -> List[float]:
    out = error_auc(errors, thresholds)
    return [100.0 * out[f"auc@{float(t):g}"] for t in thresholds]


# ----------------------------------------------------------------------------- extraction
@dataclass
class _Image:
    tensor: torch.Tensor  # [C, H, W] float in [0, 1], in the pipeline's (possibly resized) frame
    size: Tuple[int, int]  # (W, H) as loaded
    wf: Any  # Wireframe, in the pipeline's (possibly resized) frame
    scale: Tuple[float, float]  # wireframe px per loaded px (x, y)
    bench_index: Optional[np.ndarray] = None  # wireframe line -> row of the benchmark's segments


def _scale_of(wf, size: Tuple[int, int]) -> Tuple[float, float]:
    w, h = wf.image_size
    return float(w) / size[0], float(h) / size[1]


def extract_image(pipe, image: Any, segments: Optional[np.ndarray] = None, max_given_lines: Optional[int] = 1000) -> _Image:
    """Wireframe of one image with the pipeline; with ``segments`` (``[L, 2, 2]``) use those lines."""
    from ..io import load_image

    from ..io import resize_image

    tensor, size = load_image(image)
    frame, _ = resize_image(tensor, getattr(pipe, "resize", None))  # what the pipeline sees
    if segments is None:
        wf = pipe.extract(frame)
        return _Image(frame, size, wf, _scale_of(wf, size))
    from ..lines import assemble_wireframe, merge_endpoints
    from ..lines.lsd import lines_from_segments

    seg = np.asarray(segments, np.float64).reshape(-1, 2, 2)
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1)
    keep = np.argsort(-length, kind="stable")
    if max_given_lines is not None:
        keep = keep[:max_given_lines]
    keep = np.sort(keep)  # keep the benchmark's order among the kept rows
    img = frame.to(pipe.device)
    w, h = int(img.shape[-1]), int(img.shape[-2])
    sx, sy = w / size[0], h / size[1]
    seg_px = (seg[keep] + 0.5) * np.array([sx, sy]) - 0.5
    seg_px[..., 0] = np.clip(seg_px[..., 0], 0, w - 1)
    seg_px[..., 1] = np.clip(seg_px[..., 1], 0, h - 1)
    lines = lines_from_segments(torch.as_tensor(seg_px, dtype=torch.float32, device=pipe.device),
                                scores=torch.as_tensor(length[keep], dtype=torch.float32, device=pipe.device),
                                image_size=(w, h))
    junc = merge_endpoints(lines, radius=pipe.merge_radius)
    feats, jdesc = pipe.extractor.extract(img, extra_points=junc.junctions.to(pipe.device))
    wf = assemble_wireframe(feats, lines, junc, jdesc, radius=pipe.merge_radius)
    bench = keep[wf.line_index.cpu().numpy()]
    return _Image(frame, size, wf, (sx, sy), bench)


def scale_matrix(s: Tuple[float, float]) -> np.ndarray:
    """``[3, 3]`` map from loaded pixels to resized pixels, pixel centres at integers:
    ``x_new = (x_old + 0.5) * s - 0.5`` (the inverse of :func:`lightgluestick.io.unscale_points`)."""
    sx, sy = s
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def scaled_h(H: np.ndarray, s0: Tuple[float, float], s1: Tuple[float, float]) -> np.ndarray:
    """H in loaded pixels -> H between the two wireframe frames."""
    if tuple(s0) == (1.0, 1.0) and tuple(s1) == (1.0, 1.0):
        return H
    Hs = scale_matrix(s1) @ H @ np.linalg.inv(scale_matrix(s0))
    return Hs / Hs[2, 2]


# ----------------------------------------------------------------------------- methods
class Method:
    def __init__(self, name: str, fn: Callable, needs_images: bool, device: torch.device):
        self.name, self.fn, self.needs_images, self.device = name, fn, needs_images, device

    def __call__(self, data: Dict[str, Any], im0: _Image, im1: _Image) -> Tuple[Dict[str, Any], float]:
        sync = self.device.type == "cuda"
        if sync:
            torch.cuda.synchronize(self.device)
        t = time.perf_counter()
        with torch.inference_mode():
            if self.needs_images:
                out = self.fn(data, image0=im0.tensor, image1=im1.tensor)
            else:
                out = self.fn(data)
        if sync:
            torch.cuda.synchronize(self.device)
        return out, (time.perf_counter() - t) * 1e3


def check_names(value: Union[str, Sequence[str]], allowed: Sequence[str], what: str) -> Tuple[str, ...]:
    """A comma-separated string or a sequence of names, each in ``allowed``, none twice; ``what`` is the
    singular noun for the messages ("method", "dataset"). Raises :class:`EvalUsageError`."""
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    names = tuple(value)
    if not names:
        raise EvalUsageError(f"no {what}s given")
    unknown = [v for v in names if v not in allowed]
    if unknown:
        raise EvalUsageError(f"unknown {what}(s) {', '.join(unknown)}; choose among {', '.join(allowed)}")
    if len(set(names)) != len(names):
        raise EvalUsageError(f"duplicate {what}s in {','.join(names)}")
    return names


def check_methods(methods: Union[str, Sequence[str]]) -> Tuple[str, ...]:
    return check_names(methods, METHODS, "method")


def build_methods(methods: Sequence[str], pipe, baseline_kwargs: Optional[Dict[str, Dict[str, Any]]] = None
                  ) -> Dict[str, Method]:
    """The callables of ``methods`` (``"ours"`` = ``pipe.matcher``), on the pipeline's device."""
    from ..matching.baselines import NEEDS_IMAGES, build_baseline

    baseline_kwargs = baseline_kwargs or {}
    out = {}
    for name in check_methods(methods):
        if name == "ours":
            out[name] = Method(name, pipe.matcher, False, pipe.device)
            continue
        b = build_baseline(name, **baseline_kwargs.get(name, {}))
        if isinstance(b, torch.nn.Module):
            b = b.to(pipe.device).eval()
        out[name] = Method(name, b, name in NEEDS_IMAGES, pipe.device)
    return out


def _build_pipeline(pipeline_kwargs: Optional[Dict[str, Any]]):
    from ..pipeline import Pipeline

    kw = dict(features="aliked", lines="opencv", max_keypoints=2048, max_lines=250)
    kw.update(pipeline_kwargs or {})
    return Pipeline(**kw)


def _pairs(dataset: Union[str, Sequence[EvalPair]], root, dataset_kwargs, max_pairs) -> Tuple[str, List[EvalPair]]:
    if isinstance(dataset, str):
        if dataset not in DATASETS:
            raise EvalUsageError(f"unknown dataset {dataset!r}; choose one of {', '.join(sorted(DATASETS))}")
        try:
            pairs = load_dataset(dataset, root, **(dataset_kwargs or {}))
        except DatasetNotFoundError as e:
            raise EvalUsageError(str(e)) from None
        name = dataset
    else:
        pairs, name = list(dataset), "custom"
    if max_pairs is not None:
        if isinstance(max_pairs, bool) or not isinstance(max_pairs, int) or max_pairs < 1:
            raise EvalUsageError(f"max_pairs must be a positive integer (or None: all pairs), got {max_pairs!r}")
        pairs = pairs[:max_pairs]
    if not pairs:
        raise EvalUsageError(f"dataset {name!r} has no pairs")
    return name, pairs


def to_numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().float().cpu().numpy() if t.is_floating_point() else t.detach().cpu().numpy()


def _matched(m0: torch.Tensor) -> Tuple[np.ndarray, np.ndarray]:
    m = m0.reshape(-1).cpu().numpy()
    i = np.flatnonzero(m >= 0)
    return i, m[i]


def _ransac(kind: str, out, im0: _Image, im1: _Image, threshold: float, seed: int):
    from ..geometry import estimate_homography

    p0 = p1 = l0 = l1 = None
    if kind in ("points", "points+lines") and "matches0" in out:
        i, j = _matched(out["matches0"])
        if len(i):
            p0, p1 = to_numpy(im0.wf.nodes)[i], to_numpy(im1.wf.nodes)[j]
    if kind in ("lines", "points+lines") and "line_matches0" in out:
        i, j = _matched(out["line_matches0"])
        if len(i):
            l0, l1 = to_numpy(im0.wf.orig_lines)[i], to_numpy(im1.wf.orig_lines)[j]
    if p0 is None and l0 is None:
        return None, {}
    try:
        return estimate_homography(p0, p1, l0, l1, threshold=threshold, seed=seed)
    except (ValueError, np.linalg.LinAlgError) as e:  # counted as a failure, reported in "warnings"
        return None, {"error": f"{type(e).__name__}: {e}"}


def keypoint_only(pred_matches0: np.ndarray, gt_kp: np.ndarray, j0: int, j1: int) -> Tuple[np.ndarray, np.ndarray]:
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


def gt_homography(im0: _Image, im1: _Image, H: np.ndarray):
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
    dataset: Union[str, Sequence[EvalPair]] = "oxford_affine",
    root: Optional[Union[str, Path]] = None,
    methods: Union[str, Sequence[str]] = DEFAULT_METHODS,
    out: Optional[Union[str, Path]] = None,
    pipeline_kwargs: Optional[Dict[str, Any]] = None,
    seed: int = 0,
    progress: bool = True,
    ransac_threshold: float = 2.0,
    max_pairs: Optional[int] = None,
    dataset_kwargs: Optional[Dict[str, Any]] = None,
    baseline_kwargs: Optional[Dict[str, Dict[str, Any]]] = None,
    max_given_lines: Optional[int] = 1000,
    pipeline: Any = None,
) -> Dict[str, Any]:
    """Evaluate matchers on a homography dataset (protocol in the module docstring).

    Args:
        dataset: a name of :data:`~lightgluestick.eval.datasets.DATASETS` or a list of :class:`EvalPair`.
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
    name, pairs = _pairs(dataset, root, dataset_kwargs, max_pairs)
    if not any(p.H_0to1 is not None or p.gt_line_matches is not None for p in pairs):
        raise EvalUsageError(f"dataset {name!r} has neither homographies nor line ground truth")
    pipe = pipeline if pipeline is not None else _build_pipeline(pipeline_kwargs)
    fns = build_methods(methods, pipe, baseline_kwargs)
    pools = {m: {"points": APAccumulator(), "keypoints": APAccumulator(), "lines": APAccumulator()} for m in methods}
    errors = {m: {k: [] for k in RANSAC_KINDS} for m in methods}
    times = {m: [] for m in methods}
    per_pair: List[Dict[str, Any]] = []
    warnings: List[str] = []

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
        from ..types import pair_inputs

        data = pair_inputs(im0.wf, im1.wf)
        data["orig_lines0"], data["orig_lines1"] = im0.wf.orig_lines[None], im1.wf.orig_lines[None]
        row: Dict[str, Any] = {"name": pair.name, "nodes": (im0.wf.num_nodes, im1.wf.num_nodes),
                               "lines": (im0.wf.num_lines, im1.wf.num_lines)}
        for m, fn in fns.items():
            res, ms = fn(data, im0, im1)
            times[m].append(ms)
            entry: Dict[str, Any] = {"ms": ms}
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
                    from ..geometry.homography import corner_error

                    Hest, info = _ransac(kind, res, im0, im1, ransac_threshold, seed + k)
                    if "error" in info:
                        warnings.append(f"{pair.name} {m} {kind}: RANSAC raised {info['error']}")
                    err = corner_error(None if Hest is None else np.asarray(Hest, np.float64), H, im0.wf.image_size)
                    errors[m][kind].append(err)
                    entry[f"err_{kind}"] = err
            row[m] = entry
        per_pair.append(row)

    results: Dict[str, Any] = {"dataset": name, "num_pairs": len(pairs), "methods": {}, "per_pair": per_pair,
                               "warnings": warnings,
                               "config": {"methods": list(methods), "seed": seed, "ransac_threshold": ransac_threshold,
                                          "max_given_lines": max_given_lines,
                                          "pipeline": _pipeline_config(pipe, pipeline_kwargs)}}
    for m in methods:
        r: Dict[str, Any] = {"ms": float(np.median(times[m])) if times[m] else float("nan")}
        if m in POINT_METHODS and pools[m]["points"].num_pos:
            r["points"] = _summary(pools[m]["points"])
        if m in POINT_METHODS and pools[m]["keypoints"].num_pos:
            r["keypoints"] = _summary(pools[m]["keypoints"])
        if m in LINE_METHODS and pools[m]["lines"].num_pos:
            r["lines"] = _summary(pools[m]["lines"])
        r["auc"] = {kind: _auc_percent(errors[m][kind], AUC_THRESHOLDS) for kind in RANSAC_KINDS if errors[m][kind]}
        r["median_error"] = {kind: float(np.median(errors[m][kind])) for kind in RANSAC_KINDS if errors[m][kind]}
        results["methods"][m] = r
    results["markdown"] = format_markdown(results)
    if out is not None:
        _save(results, pools, Path(out))
    return results


AUC_THRESHOLDS = (1.0, 3.0, 5.0)
POSE_THRESHOLDS = (5.0, 10.0, 20.0)


def _add_benchmark_lines(pool: APAccumulator, lm: np.ndarray, ls: np.ndarray, im0: _Image, im1: _Image, gt: LineGT) -> None:
    """Line predictions against the benchmark's real GT groups (indices mapped to its segment rows)."""
    i = np.flatnonzero(lm >= 0)
    pairs = np.stack([im0.bench_index[i], im1.bench_index[lm[i]]], 1) if len(i) else np.zeros((0, 2), np.int64)
    add_scored_matches(pool, ls[i], gt.is_correct(pairs), gt.num_gt)


def _pipeline_config(pipe, kwargs) -> Dict[str, Any]:
    cfg = {k: v for k, v in (kwargs or {}).items() if isinstance(v, (int, float, str, type(None)))}
    cfg.update(features=getattr(pipe, "features_name", None), max_lines=getattr(pipe, "max_lines", None),
               device=str(getattr(pipe, "device", "")))
    return cfg


def _fmt(v: Optional[float], digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def format_markdown(results: Dict[str, Any]) -> str:
    """Markdown table(s) of :func:`evaluate_homography` or :func:`evaluate_pose` results."""
    if results.get("task") == "pose":
        th = results.get("thresholds", POSE_THRESHOLDS)
        ths = "/".join(f"{t:g}" for t in th)
        head = (["method"] + [f"pose AUC@{ths}° {k}" for k in RANSAC_KINDS] + [f"median ° {k}" for k in RANSAC_KINDS]
                + ["matcher ms"])
        lines = [f"**{results['dataset']}** ({results['num_pairs']} pairs, H → pose, dominant plane)", "",
                 "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for m, r in results["methods"].items():
            cells = [m]
            for k in RANSAC_KINDS:
                auc = r.get("auc", {}).get(k)
                cells.append("/".join(_fmt(v) for v in auc) if auc else "–")
            cells += [_fmt(r.get("median_error", {}).get(k)) for k in RANSAC_KINDS]
            cells.append(_fmt(r.get("ms")))
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"
    th = AUC_THRESHOLDS
    ths = "/".join(f"{t:g}" for t in th)
    head = ["method", "pt P", "pt R", "pt AP", "kp AP", "line P", "line R", "line AP"]
    head += [f"H AUC@{ths} {k}" for k in RANSAC_KINDS] + ["matcher ms"]
    lines = [f"**{results['dataset']}** ({results['num_pairs']} pairs)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, r in results["methods"].items():
        cells = [m]
        for kind in ("points", "lines"):
            s = r.get(kind)
            cells += [_fmt(s["precision"]), _fmt(s["recall"]), _fmt(s["ap"])] if s else ["–"] * 3
            if kind == "points":
                cells.append(_fmt(r["keypoints"]["ap"]) if r.get("keypoints") else "–")
        for k in RANSAC_KINDS:
            auc = r.get("auc", {}).get(k)
            cells.append("/".join(_fmt(v) for v in auc) if auc else "–")
        cells.append(_fmt(r.get("ms")))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "P/R/AP: pooled over pairs, % (points = all wireframe nodes; kp = the keypoints alone, GT among "
              "keypoints, a keypoint matched to a junction counts as wrong; lines = detected segments); "
              f"H AUC: corner-error AUC (%) of the homography from point, line or both matches "
              f"(RANSAC threshold {results.get('config', {}).get('ransac_threshold', '?')} px); "
              "matcher ms: median per pair."]
    return "\n".join(lines) + "\n"


def json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.ndarray,)):
        return o.tolist()
    if isinstance(o, (tuple, Path)):
        return str(o)
    return str(o)


def _save(results: Dict[str, Any], pools: Optional[Dict[str, Dict[str, APAccumulator]]], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1, default=json_default))
    (out / "table.md").write_text(results["markdown"])
    if not pools:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for kind in ("points", "lines"):
        curves = {}
        for m, p in pools.items():
            if p[kind].num_pos:
                c = p[kind].compute()["curve"]
                if len(c["recall"]):
                    curves[m] = (c["precision"] / 100.0, c["recall"] / 100.0)
        if not curves:
            continue
        fig, ax = plt.subplots(figsize=(5, 4))
        for m, (prec, rec) in curves.items():
            ap = results["methods"][m].get(kind, {}).get("ap", float("nan"))
            ax.plot(rec, prec, label=f"{m} (AP {ap:.1f})")
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.set_title(f"{results['dataset']}: {kind}")
        ax.legend(loc="lower left", fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f"pr_{kind}.png", dpi=120)
        plt.close(fig)


# ----------------------------------------------------------------------------- pose evaluation
def evaluate_pose(
    dataset: Union[str, Sequence[EvalPair]] = "scannet_sample",
    root: Optional[Union[str, Path]] = None,
    methods: Union[str, Sequence[str]] = DEFAULT_METHODS,
    out: Optional[Union[str, Path]] = None,
    pipeline_kwargs: Optional[Dict[str, Any]] = None,
    seed: int = 0,
    progress: bool = True,
    ransac_threshold: float = 2.0,
    thresholds: Sequence[float] = POSE_THRESHOLDS,
    max_pairs: Optional[int] = None,
    baseline_kwargs: Optional[Dict[str, Dict[str, Any]]] = None,
    pipeline: Any = None,
) -> Dict[str, Any]:
    """Relative pose through a homography ("dominant plane", paper's ScanNet table), AUC at ``thresholds``°.

    For each method and each of points / lines / points+lines: H by :func:`estimate_homography`,
    then :func:`~lightgluestick.geometry.pose.pose_from_homography` with the intrinsics (scaled to
    the pipeline's frame) on the inlier point matches (for lines only: the endpoints of the inlier
    segments of image 0 and their transfer by H). Pose error = ``max(t_err, R_err)`` (§3.3);
    failures count as 180°.
    """
    from ..geometry.pose import pose_from_homography, relative_pose_error

    methods = check_methods(methods)
    name, pairs = _pairs(dataset, root, None, max_pairs)
    if any(p.K0 is None or p.K1 is None or p.T_0to1 is None for p in pairs):
        raise EvalUsageError(f"dataset {name!r} lacks intrinsics or relative poses (K0, K1, T_0to1)")
    pipe = pipeline if pipeline is not None else _build_pipeline(pipeline_kwargs)
    fns = build_methods(methods, pipe, baseline_kwargs)
    errors = {m: {k: [] for k in RANSAC_KINDS} for m in methods}
    times = {m: [] for m in methods}
    per_pair: List[Dict[str, Any]] = []
    warnings: List[str] = []
    from tqdm.auto import tqdm

    from ..types import pair_inputs

    for k, pair in enumerate(tqdm(pairs, desc=f"pose {name}", disable=not progress)):
        src0, src1 = pair.images()
        im0, im1 = extract_image(pipe, src0), extract_image(pipe, src1)
        K0, K1 = scale_matrix(im0.scale) @ pair.K0, scale_matrix(im1.scale) @ pair.K1
        R_gt, t_gt = pair.T_0to1[:3, :3], pair.T_0to1[:3, 3]
        data = pair_inputs(im0.wf, im1.wf)
        data["orig_lines0"], data["orig_lines1"] = im0.wf.orig_lines[None], im1.wf.orig_lines[None]
        row: Dict[str, Any] = {"name": pair.name}
        for m, fn in fns.items():
            res, ms = fn(data, im0, im1)
            times[m].append(ms)
            entry: Dict[str, Any] = {"ms": ms}
            for kind in RANSAC_KINDS:
                if (kind != "lines" and m not in POINT_METHODS) or (kind != "points" and m not in LINE_METHODS):
                    continue
                Hest, info = _ransac(kind, res, im0, im1, ransac_threshold, seed + k)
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
    results: Dict[str, Any] = {"task": "pose", "dataset": name, "num_pairs": len(pairs), "thresholds": list(thresholds),
                               "methods": {}, "per_pair": per_pair, "warnings": warnings,
                               "config": {"methods": list(methods), "seed": seed, "ransac_threshold": ransac_threshold,
                                          "pipeline": _pipeline_config(pipe, pipeline_kwargs)}}
    for m in methods:
        results["methods"][m] = {
            "ms": float(np.median(times[m])),
            "auc": {kind: _auc_percent(e, thresholds) for kind, e in errors[m].items() if e},
            "median_error": {kind: float(np.median(e)) for kind, e in errors[m].items() if e},
        }
    results["markdown"] = format_markdown(results)
    if out is not None:
        _save(results, None, Path(out))
    return results


def _pose_points(kind, res, info, im0: _Image, im1: _Image, H: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Inlier point matches for the cheirality test of the decomposition (endpoints + H for lines only)."""
    if kind != "lines":
        i, j = _matched(res["matches0"])
        inl = np.asarray(info.get("point_inliers", np.ones(len(i), bool)), bool)
        if len(i) and inl.shape == (len(i),) and inl.any():
            return to_numpy(im0.wf.nodes)[i][inl], to_numpy(im1.wf.nodes)[j][inl]
    i, _ = _matched(res["line_matches0"]) if "line_matches0" in res else (np.zeros(0, np.int64), None)
    inl = np.asarray(info.get("line_inliers", np.ones(len(i), bool)), bool)
    if not len(i) or inl.shape != (len(i),) or not inl.any():
        return np.zeros((0, 2)), np.zeros((0, 2))
    p0 = to_numpy(im0.wf.orig_lines)[i][inl].reshape(-1, 2).astype(np.float64)
    x = np.concatenate([p0, np.ones((len(p0), 1))], 1) @ H.T
    ok = np.abs(x[:, 2]) > 1e-12
    return p0[ok], x[ok, :2] / x[ok, 2:]


# ----------------------------------------------------------------------------- command line
def _parser(task: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"lightgluestick eval {task}", description=(
        "Evaluate point and line matching on a homography dataset." if task == "homography" else
        "Relative pose through a homography (dominant plane) on scannet_sample."))
    if task == "homography":
        p.add_argument("--dataset", default="oxford_affine", help=f"one of {', '.join(sorted(DATASETS))}")
    else:
        p.add_argument("--dataset", default="scannet_sample")
    p.add_argument("--root", default=None, help="dataset folder (default: <data root>/<dataset>)")
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS), help=f"comma-separated, among {','.join(METHODS)}")
    p.add_argument("--out", default=None, help="folder for results.json, table.md and plots")
    p.add_argument("--weights", default=None, help="matcher weights of 'ours' (name or path)")
    p.add_argument("--features", default="aliked")
    p.add_argument("--lines", default="opencv", help="line detector: opencv or pytlsd")
    p.add_argument("--max-keypoints", type=int, default=2048)
    p.add_argument("--max-lines", type=int, default=250)
    p.add_argument("--resize", type=int, default=None)
    p.add_argument("--device", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ransac-threshold", type=float, default=2.0)
    p.add_argument("--max-pairs", type=int, default=None)
    if task == "homography":
        p.add_argument("--n-pairs", type=int, default=None, help="synthetic_homography: number of pairs")
        p.add_argument("--detector", default=None, help="line_matching_benchmark: auto, lsd or ed")
    p.add_argument("--no-progress", action="store_true")
    return p


class _ArgError(Exception):
    pass


def _parse(task: str, argv: Optional[Sequence[str]]):
    p = _parser(task)

    def error(message):  # one line, exit code 2, no usage dump
        raise _ArgError(message)

    p.error = error  # type: ignore[method-assign]
    return p.parse_args(list(argv) if argv is not None else None)


def _main(task: str, argv: Optional[Sequence[str]]) -> int:
    prog = f"lightgluestick eval {task}"
    try:
        args = _parse(task, argv)
    except _ArgError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    pkw = {k: v for k, v in dict(features=args.features, lines=args.lines, max_keypoints=args.max_keypoints,
                                  max_lines=args.max_lines, resize=args.resize, device=args.device,
                                  weights=args.weights).items() if v is not None}
    try:
        if task == "homography":
            dkw = {}
            if args.n_pairs is not None:
                dkw["n_pairs"] = args.n_pairs
            if args.detector is not None:
                dkw["detector"] = args.detector
            if args.dataset not in DATASETS:
                raise EvalUsageError(f"unknown dataset {args.dataset!r}; choose one of {', '.join(sorted(DATASETS))}")
            res = evaluate_homography(args.dataset, root=args.root, methods=args.methods, out=args.out,
                                      pipeline_kwargs=pkw, seed=args.seed, progress=not args.no_progress,
                                      ransac_threshold=args.ransac_threshold, max_pairs=args.max_pairs,
                                      dataset_kwargs=dkw)
        else:
            res = evaluate_pose(args.dataset, root=args.root, methods=args.methods, out=args.out,
                                pipeline_kwargs=pkw, seed=args.seed, progress=not args.no_progress,
                                ransac_threshold=args.ransac_threshold, max_pairs=args.max_pairs)
    except (EvalUsageError, ValueError, TypeError, FileNotFoundError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2
    print(res["markdown"])
    if args.out is not None:
        print(f"wrote {Path(args.out) / 'results.json'}", file=sys.stderr)
    return 0


def main_homography(argv: Optional[Sequence[str]] = None) -> int:
    """``lightgluestick eval homography [--dataset NAME] [--root DIR] [--methods a,b] [--out DIR] ...``."""
    return _main("homography", argv)


def main_pose(argv: Optional[Sequence[str]] = None) -> int:
    """``lightgluestick eval pose [--dataset scannet_sample] [--root DIR] [--methods a,b] [--out DIR] ...``."""
    return _main("pose", argv)


__all__ = ["evaluate_homography", "evaluate_pose", "format_markdown", "main_homography", "main_pose",
           "build_methods", "check_methods", "add_scored_matches", "METHODS", "DEFAULT_METHODS",
           "EvalUsageError", "AUC_THRESHOLDS", "POSE_THRESHOLDS"]
