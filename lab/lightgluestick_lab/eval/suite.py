"""The no-regression suite (layer 5): ``lightgluestick eval suite``.

One run evaluates several matchers on several datasets at the :class:`~lightgluestick.pipeline.Pipeline`'s
default settings (full resolution, its default ``max_keypoints`` / ``max_lines`` / ``merge_radius``
and the ``filter_threshold`` its matcher really uses) and writes one table.

Protocol (the GT, AP and correctness rules of :func:`lightgluestick_lab.eval.homography.evaluate_homography`):

* Every image is extracted **once** by one pipeline (ALIKED keypoints, OpenCV LSD, wireframe), also
  when several pairs share it (oxford_affine's ``img1``, :class:`ImageCache`); every method matches
  the same wireframes. ``line_matching_benchmark`` runs on the benchmark's own
  segments and GT groups (``detector="auto"``: LSD, EDLines for leuven and ubc), its point metrics on
  the 6 pairs with a homography.
* Points: GT from the homography (docs/reference.md §2.1: mutual nearest neighbour under ``pos_th``
  = 3 px, unmatched beyond ``neg_th`` = 5 px, ``-2`` = ignore in between). A returned match is
  *judged* unless its row's GT is ``-2``; it is *correct* when it equals the GT label; precision =
  correct / judged (the existing pooled precision, §3.2). Two counts: **kp** (the primary
  comparison with LightGlue-ALIKED: GT among the keypoints alone, a keypoint matched to a junction is
  wrong, junction rows are not counted; :func:`lightgluestick_lab.eval.homography.keypoint_only`) and **all
  nodes** (junctions + keypoints, GT on all nodes). The JSON also holds **kp+j** counts (keypoint rows,
  a keypoint matched to a junction judged by the all-node GT:
  :func:`lightgluestick_lab.eval.homography.keypoint_rows_junction_gt`), because the wireframe drops the
  keypoints near line endpoints and a keypoint's true partner is then often a junction.
* **Gate** (:func:`lightgluestick_lab.eval.gate.gate`, :data:`~lightgluestick_lab.eval.gate.GATE`): for every ``ours`` column, when ``lightglue`` and
  ``lg-endpoints`` ran too, a second table says per dataset whether it returns >= 0.97x LightGlue's
  correct keypoint matches at a precision at most 1 point lower (under kp and under kp+j), >= 1.2x
  LG+Endpoints' correct line matches at a line precision at most 2 points lower, no collapsed pair, and
  at most 1 point of homography AUC@5 (points + lines) below the ``ours`` column (the shipped default).
* **Homography AUC** per method: the mean corner error of the homography the hybrid RANSAC
  (:func:`lightgluestick_lab.eval.protocol.ransac_homography`) finds from its point matches, its line matches
  and both, as AUC@1/3/5 px (failures count as infinite errors), on every pair with a homography.
* Lines (methods that match lines): homography GT on the detected segments (§2.2) or the
  benchmark's groups (a match is correct when both segments lie in one group; no ignore label).
* **Collapsed pairs**: pairs where ``lightglue`` (LightGlue-ALIKED on the keypoints) has at least
  :data:`COLLAPSE_MIN_CORRECT` correct kp matches and the method fewer than
  :data:`COLLAPSE_RATIO` times as many.
* AP: pooled VOC AP (§3.2) of the points (all nodes), the kp points and the lines.
* Matcher ms: mean (and median, in the JSON) of the matching call alone per pair.

Methods: ``ours`` (the pipeline's default weights), ``ours@NAME_OR_PATH`` (the same network with
other weights: a registry name or a checkpoint file, built like the pipeline's matcher, same
thresholds), and the baselines of :mod:`lightgluestick_lab.baselines` (``lg-endpoints``,
``lightglue``, ``nn``, ``lbd``), with the pipeline's ``filter_threshold`` as their point and line
threshold where they have one. ``lg-endpoints`` is that module's baseline (kornia LightGlue with the
LightGlue-ALIKED file on all nodes, lines by pairing endpoint probabilities), as in ``eval homography``;
``ours@aliked-lightglue`` is the same file converted "on endpoints" into our network (the init of the
shipped weights): its point matches and scores equal ``lg-endpoints``' exactly, its line matches come
from the network's line head and differ.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lightgluestick import options
from lightgluestick.argtypes import count_arg

from .datasets import SYNTHETIC_DATASETS, DatasetNotFoundError, EvalPair, LineGT, load_dataset
from .gate import GATE, format_gate, gate, gate_verdicts
from .homography import gt_homography, keypoint_only, keypoint_rows_junction_gt
from .metrics import APAccumulator
from .protocol import (
    AUC_THRESHOLDS,
    RANSAC_KINDS,
    EvalUsageError,
    add_scored_matches,
    extract_image,
    ransac_homography,
    scaled_h,
    to_numpy,
)
from .report import json_default
from .suite_methods import (
    ALLOWED_DATASETS,
    BASE_METHODS,
    COLLAPSE_MIN_CORRECT,
    COLLAPSE_RATIO,
    DEFAULT_N_PAIRS,
    MAX_GIVEN_LINES,
    METHOD_OPTIONS,
    RANSAC_THRESHOLD,
    REFERENCE,
    SUITE_DATASETS,
    SUITE_METHODS,
    MethodSpec,
    build_suite_methods,
    check_datasets,
    check_positive,
    frontend_variants,
    method_radii,
    parse_methods,
)
from .suite_table import collapsed, dataset_summary, format_suite, match_counts, precision


def _line_counts(lm: np.ndarray, ls: np.ndarray, im0, im1, given: LineGT | None, gt_lines: np.ndarray | None,
                 pool: APAccumulator) -> dict[str, int] | None:
    if given is not None:
        i = np.flatnonzero(lm >= 0)
        rows = np.stack([im0.bench_index[i], im1.bench_index[lm[i]]], 1) if len(i) else np.zeros((0, 2), np.int64)
        ok = given.is_correct(rows)
        add_scored_matches(pool, ls[i], ok, given.num_gt)
        return {"returned": len(i), "judged": len(i), "correct": int(ok.sum()), "positives": int(given.num_gt)}
    if gt_lines is None:
        return None
    pool.add(lm, ls, gt_lines)
    return match_counts(lm, gt_lines)


def _corner_errors(spec: MethodSpec, res: dict[str, Any], im0, im1, H_0to1: np.ndarray, seed: int) -> dict[str, float]:
    """Mean corner error (px, image 0's frame; inf = no model) of the homography that the hybrid RANSAC
    (:func:`lightgluestick_lab.eval.protocol.ransac_homography`, threshold :data:`RANSAC_THRESHOLD`) finds from the
    method's point matches, line matches and both, for the kinds the method returns."""
    from lightgluestick.geometry.homography import corner_error

    H = scaled_h(H_0to1, im0.scale, im1.scale)
    out: dict[str, float] = {}
    for kind in RANSAC_KINDS:
        if (kind != "lines" and not spec.points) or (kind != "points" and not spec.lines):
            continue
        Hest, _ = ransac_homography(kind, res, im0, im1, RANSAC_THRESHOLD, seed)
        out[kind] = float(corner_error(None if Hest is None else np.asarray(Hest, np.float64), H, im0.wf.image_size))
    return out


class ImageCache:
    """Extract each image file once per dataset: ``get(source, segments)`` calls ``extract`` only the
    first time a file is asked for, and keeps the result only while later pairs still need it.

    ``sources``: every ``(image, segments)`` the dataset will ask for, in order (in-memory images are
    never cached: they are regenerated per pair). A file given with other segments is another entry.
    """

    def __init__(self, extract, sources: Sequence[tuple[Any, Any]]):
        self.extract, self.calls = extract, 0
        self._left: dict[Any, int] = {}
        for src, seg in sources:
            key = self._key(src, seg)
            if key is not None:
                self._left[key] = self._left.get(key, 0) + 1
        self._kept: dict[Any, Any] = {}

    @staticmethod
    def _key(src: Any, seg: Any) -> tuple[str, int] | None:
        return (str(Path(src).resolve()), id(seg)) if isinstance(src, (str, Path)) else None

    def get(self, src: Any, seg: Any = None) -> Any:
        key = self._key(src, seg)
        if key is not None and key in self._kept:
            im = self._kept[key]
        else:
            self.calls += 1
            im = self.extract(src, seg)
        if key is not None:
            self._left[key] = self._left.get(key, 1) - 1
            if self._left[key] > 0:
                self._kept[key] = im
            else:
                self._kept.pop(key, None)
        return im


def _load_pairs(name: str, root: Path | None, n_pairs: int, seed: int, max_pairs: int | None) -> list[EvalPair]:
    kw: dict[str, Any] = {"n_pairs": n_pairs, "seed": seed} if name in SYNTHETIC_DATASETS else {}
    if name == "line_matching_benchmark":
        kw["detector"] = "auto"
    folder = None
    if root is not None:
        folder = root / ("line_images" if name in SYNTHETIC_DATASETS else name)
    try:
        pairs = load_dataset(name, folder, **kw)
    except DatasetNotFoundError as e:
        raise EvalUsageError(str(e)) from None
    if max_pairs is not None:
        pairs = pairs[:max_pairs]
    if not pairs:
        raise EvalUsageError(f"dataset {name!r} has no pairs")
    return pairs


def run_suite(
    methods: str | Sequence[str] = SUITE_METHODS,
    datasets: str | Sequence[str] = SUITE_DATASETS,
    out: str | Path | None = None,
    root: str | Path | None = None,
    n_pairs: int = DEFAULT_N_PAIRS,
    max_pairs: int | None = None,
    seed: int = 0,
    pipeline_kwargs: dict[str, Any] | None = None,
    pipeline: Any = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the no-regression suite; return (and with ``out`` write) the results.

    Args:
        methods: method names (:data:`BASE_METHODS` or ``ours@WEIGHTS``), comma-separated or a list.
            ``lightglue`` is added (as the collapse reference) when missing.
        datasets: among :data:`ALLOWED_DATASETS` (default :data:`SUITE_DATASETS`).
        out: folder for ``suite.md``, ``suite.json`` and (when the gate's reference columns ran) ``gate.json``.
        root: data root holding the dataset folders (default :func:`lightgluestick.paths.data_root`).
        n_pairs: pairs of each synthetic set; seed: their seed.
        max_pairs: the first ``max_pairs`` pairs of every dataset.
        pipeline_kwargs: overrides of the :class:`~lightgluestick.pipeline.Pipeline` defaults (tests).
        pipeline: an existing pipeline to use instead (built with the default weights, or with
            ``pipeline_kwargs["weights"]``: that is what the settings record for ``ours``).

    Returns:
        ``{"task": "suite", "settings": {...}, "datasets": {name: {"num_pairs", "methods": {label: ...},
        "per_pair": [...]}}, "markdown": str}``.
    """
    specs = parse_methods(methods)
    if REFERENCE not in [s.label for s in specs]:
        specs.append(MethodSpec(REFERENCE, REFERENCE))
        print(f"eval suite: adding {REFERENCE!r} (the reference of the collapsed-pairs count)", file=sys.stderr)
    names = check_datasets(datasets)
    check_positive("n_pairs", n_pairs)
    check_positive("max_pairs", max_pairs)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise EvalUsageError(f"seed must be a non-negative integer, got {seed!r}")
    root_p = Path(root) if root is not None else None
    if root_p is not None and not root_p.is_dir():
        raise EvalUsageError(f"data root not found: {root_p}")
    loaded = {name: _load_pairs(name, root_p, n_pairs, seed, max_pairs) for name in names}

    if pipeline is None:
        from lightgluestick.pipeline import Pipeline

        pipeline = Pipeline(**(pipeline_kwargs or {}))
    pipe = pipeline
    fns, method_info = build_suite_methods(specs, pipe, (pipeline_kwargs or {}).get("weights"), pipeline_kwargs)
    radius = method_radii(specs, fns, pipe, radius_given="merge_radius" in (pipeline_kwargs or {}))
    pipes = frontend_variants(pipe, radius.values())
    for s in specs:
        method_info[s.label]["merge_radius"] = radius[s.label]
    from ..gt import gt_point_matches_homography

    gt_sig = inspect.signature(gt_point_matches_homography).parameters
    settings = {
        "methods": {s.label: method_info[s.label] for s in specs},
        "datasets": list(names),
        "features": pipe.features_name,
        "max_keypoints": int(pipe.extractor.max_keypoints),
        "max_lines": int(pipe.max_lines),
        "merge_radius": float(pipe.merge_radius),
        "resize": pipe.resize,
        "line_detector": getattr(pipe.line_detector, "method", None),
        "filter_threshold": float(pipe.matcher.conf.filter_threshold),
        "depth_confidence": float(pipe.matcher.conf.depth_confidence),
        "width_confidence": float(pipe.matcher.conf.width_confidence),
        "point_gt_px": {"positive": float(gt_sig["pos_th"].default), "negative": float(gt_sig["neg_th"].default)},
        "collapse": {"reference": REFERENCE, "counts": "kp correct", "min_reference_correct": COLLAPSE_MIN_CORRECT,
                     "ratio": COLLAPSE_RATIO},
        "line_matching_benchmark": {"detector": "auto", "max_given_lines": MAX_GIVEN_LINES},
        "homography_auc": {"ransac_threshold_px": RANSAC_THRESHOLD, "thresholds_px": list(AUC_THRESHOLDS),
                           "kinds": list(RANSAC_KINDS)},
        "synthetic": {"n_pairs": n_pairs, "seed": seed, "split": "auto (val.txt)"},
        "max_pairs": max_pairs,
        "device": str(pipe.device),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
    from tqdm.auto import tqdm

    from lightgluestick.types import pair_inputs

    t_start, cpu_start = time.perf_counter(), time.process_time()
    results: dict[str, Any] = {"task": "suite", "settings": settings, "datasets": {}}
    bar = tqdm(total=sum(len(p) for p in loaded.values()), desc="suite", disable=not progress)
    for name, pairs in loaded.items():
        bar.set_description(f"suite {name}")
        pools = {s.label: {k: APAccumulator() for k in ("points", "keypoints", "lines")} for s in specs}
        per_pair: list[dict[str, Any]] = []

        def segments(p: EvalPair, i: int) -> np.ndarray | None:
            g = p.gt_line_matches
            return None if g is None else (g.segments0 if i == 0 else g.segments1)

        sources = [(path, segments(p, i)) for p in pairs
                   for i, path in enumerate((p.image0_path, p.image1_path)) if path is not None]
        caches = {r: ImageCache(lambda src, seg, fp=fp: extract_image(fp, src, seg, MAX_GIVEN_LINES), sources)
                  for r, fp in pipes.items()}
        for k, pair in enumerate(pairs):
            given = pair.gt_line_matches
            src0, src1 = pair.images()
            views: dict[float, dict[str, Any]] = {}
            stage_ms = {"extract": 0.0, "gt": 0.0}
            for r, cache in caches.items():  # the pipeline's front-end first, then the others (method_radii)
                t0 = time.perf_counter()
                v: dict[str, Any] = {"im": (cache.get(src0, segments(pair, 0)), cache.get(src1, segments(pair, 1)))}
                t1 = time.perf_counter()
                im0, im1 = v["im"]
                H = None if pair.H_0to1 is None else scaled_h(pair.H_0to1, im0.scale, im1.scale)
                v["gt"] = (None, None, None) if H is None else gt_homography(im0, im1, H)
                stage_ms["extract"] += (t1 - t0) * 1e3
                stage_ms["gt"] += (time.perf_counter() - t1) * 1e3
                v["data"] = pair_inputs(im0.wf, im1.wf)
                v["data"]["orig_lines0"], v["data"]["orig_lines1"] = im0.wf.orig_lines[None], im1.wf.orig_lines[None]
                views[r] = v
            im0, im1 = views[pipe.merge_radius]["im"]
            row: dict[str, Any] = {"name": pair.name, "nodes": [im0.wf.num_nodes, im1.wf.num_nodes],
                                   "junctions": [im0.wf.num_junctions, im1.wf.num_junctions],
                                   "lines": [im0.wf.num_lines, im1.wf.num_lines], "stage_ms": stage_ms,
                                   "methods": {}}
            if len(views) > 1:  # the wireframes of the other merge radii
                row["frontends"] = {f"merge_radius={r:g}": {
                    "nodes": [v["im"][0].wf.num_nodes, v["im"][1].wf.num_nodes],
                    "junctions": [v["im"][0].wf.num_junctions, v["im"][1].wf.num_junctions],
                    "lines": [v["im"][0].wf.num_lines, v["im"][1].wf.num_lines]}
                    for r, v in views.items() if r != pipe.merge_radius}
            for key in ("scale", "angle"):
                if key in pair.meta:
                    row[key] = pair.meta[key]
            for s in specs:
                v = views[radius[s.label]]
                (im0, im1), (gt_pts, gt_kps, gt_lines), data = v["im"], v["gt"], v["data"]
                j0, j1 = im0.wf.num_junctions, im1.wf.num_junctions
                res, ms = fns[s.label](data, im0, im1)
                entry: dict[str, Any] = {"ms": ms}
                if "early_exit_layers" in res:  # adaptive depth / width: layers run, node-layers kept
                    entry["layers"] = int(res["early_exit_layers"][0])
                    p0, p1 = res.get("prune0"), res.get("prune1")
                    if p0 is not None and p1 is not None and p0.numel() + p1.numel() > 0 and entry["layers"] > 0:
                        # share of node x layer updates run: a node pruned after k layers counts k (prune = k + 1
                        # with pruning, n_layers without), over layers x nodes
                        lay = float(entry["layers"])
                        done = p0.float().clamp(max=lay).sum() + p1.float().clamp(max=lay).sum()
                        entry["node_layers"] = float(done / (lay * (p0.numel() + p1.numel())))
                if s.points and gt_pts is not None:
                    m0, s0 = to_numpy(res["matches0"][0]), to_numpy(res["matching_scores0"][0])
                    pools[s.label]["points"].add(m0, s0, gt_pts)
                    entry["points"] = match_counts(m0, gt_pts)
                    pk, gk = keypoint_only(m0, gt_kps, j0, j1)
                    pools[s.label]["keypoints"].add(pk, s0[j0:], gk)
                    entry["keypoints"] = match_counts(pk, gk)
                    entry["keypoints_j"] = match_counts(*keypoint_rows_junction_gt(m0, gt_kps, gt_pts, j0, j1))
                if s.lines and (given is not None or gt_lines is not None):
                    if "line_matches0" in res:
                        lm, ls = to_numpy(res["line_matches0"][0]), to_numpy(res["line_matching_scores0"][0])
                    else:
                        lm, ls = -np.ones(im0.wf.num_lines, np.int64), np.zeros(im0.wf.num_lines)
                    c = _line_counts(lm, ls, im0, im1, given, gt_lines, pools[s.label]["lines"])
                    if c is not None:
                        entry["lines"] = c
                if pair.H_0to1 is not None:  # geometry: the hybrid RANSAC on what the method matched
                    entry["corner_error"] = _corner_errors(s, res, im0, im1, pair.H_0to1, seed + k)
                row["methods"][s.label] = entry
            per_pair.append(row)
            bar.update(1)
        results["datasets"][name] = dataset_summary(pairs, per_pair, pools, specs)
        results["datasets"][name]["images_extracted"] = sum(c.calls for c in caches.values())
    bar.close()
    settings["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    settings["process_cpu_s"] = round(time.process_time() - cpu_start, 1)
    results["markdown"] = format_suite(results)
    if out is not None:
        out_p = Path(out)
        out_p.mkdir(parents=True, exist_ok=True)
        (out_p / "suite.json").write_text(json.dumps(results, indent=1, default=json_default))
        verdicts = gate_verdicts(results)
        if verdicts:
            (out_p / "gate.json").write_text(json.dumps(verdicts, indent=1, default=json_default))
        (out_p / "suite.md").write_text(results["markdown"])
    return results


# ----------------------------------------------------------------------------- command line
def _positive_int(name: str):
    return count_arg(name, 1)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick eval suite``: several matchers on evd, oxford_affine,
    line_matching_benchmark and the large-scale / large-rotation synthetic sets, at the pipeline's
    default settings."""
    import inspect

    d = {k: v.default for k, v in inspect.signature(run_suite).parameters.items()}
    p.add_argument("--methods", default=",".join(d["methods"]),
                   help=f"comma-separated, among {','.join(BASE_METHODS)} and ours@WEIGHTS (registry name or path)")
    p.add_argument("--datasets", default=",".join(d["datasets"]), help=f"comma-separated, among {','.join(ALLOWED_DATASETS)}")
    p.add_argument("--out", default=None, help="folder for suite.md and suite.json (None: no files)")
    p.add_argument("--root", default=None, help="data root holding the dataset folders (None: ../shared/data)")
    p.add_argument("--max-pairs", type=_positive_int("--max-pairs"), default=None,
                   help="first N pairs of every dataset (None: all)")
    p.add_argument("--n-pairs", type=_positive_int("--n-pairs"), default=d["n_pairs"],
                   help="pairs of each synthetic set")
    p.add_argument("--seed", type=int, default=d["seed"], help="seed of the synthetic sets")
    p.add_argument("--threads", type=_positive_int("--threads"), default=2, help="torch CPU threads")
    options.add_device(p)
    # overrides of the pipeline's defaults, for quick checks only
    options.add_max_keypoints(p, options.PIPELINE_DEFAULT)
    options.add_max_lines(p, options.PIPELINE_DEFAULT)
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _check_device(device: str | None) -> None:
    """``--device`` names a device of this machine (:func:`lightgluestick.frontend.resolve_device`)."""
    from lightgluestick.frontend import resolve_device

    if device is None:
        return
    try:
        resolve_device(device)
    except ValueError as exc:
        raise EvalUsageError(f"--device: {exc}") from None


def run(args: argparse.Namespace) -> int:
    """``lightgluestick eval suite``: the table on stdout, files in ``--out``; bad input raises ValueError."""
    pkw = {k: v for k, v in dict(max_keypoints=args.max_keypoints, max_lines=args.max_lines).items()
           if options.given(v)}
    if args.device is not None:
        pkw["device"] = args.device
    _check_device(args.device)
    torch.set_num_threads(args.threads)
    res = run_suite(methods=args.methods, datasets=args.datasets, out=args.out, root=args.root,
                    n_pairs=args.n_pairs, max_pairs=args.max_pairs, seed=args.seed, pipeline_kwargs=pkw,
                    progress=not args.no_progress)
    print(res["markdown"])
    if args.out is not None:
        print(f"wrote {Path(args.out) / 'suite.md'} and suite.json ({res['settings']['elapsed_s']:.0f} s)", file=sys.stderr)
    return 0


__all__ = ["ImageCache", "run_suite", "add_arguments", "run", "format_suite", "gate", "format_gate", "GATE", "match_counts", "precision", "collapsed", "parse_methods",
           "check_datasets", "build_suite_methods", "MethodSpec", "METHOD_OPTIONS", "SUITE_DATASETS", "SUITE_METHODS", "BASE_METHODS",
           "ALLOWED_DATASETS", "COLLAPSE_MIN_CORRECT", "COLLAPSE_RATIO"]

