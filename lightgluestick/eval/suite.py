"""The no-regression suite (layer 5): ``lightgluestick eval suite``.

One run evaluates several matchers on several datasets at the :class:`~lightgluestick.pipeline.Pipeline`'s
default settings (full resolution, its default ``max_keypoints`` / ``max_lines`` / ``merge_radius``
and the ``filter_threshold`` its matcher really uses) and writes one table.

Protocol (the GT, AP and correctness rules of :func:`lightgluestick.eval.homography.evaluate_homography`):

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
  wrong, junction rows are not counted; :func:`lightgluestick.eval.homography.keypoint_only`) and **all
  nodes** (junctions + keypoints, GT on all nodes). The JSON also holds **kp+j** counts (keypoint rows,
  a keypoint matched to a junction judged by the all-node GT:
  :func:`lightgluestick.eval.homography.keypoint_rows_junction_gt`), because the wireframe drops the
  keypoints near line endpoints and a keypoint's true partner is then often a junction.
* **Gate** (#11 item 6, :func:`gate`, :data:`GATE`): for every ``ours`` column, when ``lightglue`` and
  ``lg-endpoints`` ran too, a second table says per dataset whether it returns >= 0.97x LightGlue's
  correct keypoint matches at a precision at most 1 point lower (under kp and under kp+j), >= 1.2x
  LG+Endpoints' correct line matches at a line precision at most 2 points lower, and no collapsed pair.
* Lines (methods that match lines): homography GT on the detected segments (§2.2) or the
  benchmark's groups (a match is correct when both segments lie in one group; no ignore label).
* **Collapsed pairs**: pairs where ``lightglue`` (LightGlue-ALIKED on the keypoints) has at least
  :data:`COLLAPSE_MIN_CORRECT` correct kp matches and the method fewer than
  :data:`COLLAPSE_RATIO` times as many.
* AP: pooled VOC AP (§3.2) of the points (all nodes), the kp points and the lines.
* Matcher ms: mean (and median, in the JSON) of the matching call alone per pair.

Methods: ``ours`` (the pipeline's default weights), ``ours@NAME_OR_PATH`` (the same network with
other weights: a registry name or a checkpoint file, built like the pipeline's matcher, same
thresholds), and the baselines of :mod:`lightgluestick.matching.baselines` (``lg-endpoints``,
``lightglue``, ``nn``, ``lbd``), with the pipeline's ``filter_threshold`` as their point and line
threshold where they have one. ``lg-endpoints`` is that module's baseline (kornia LightGlue with the
LightGlue-ALIKED file on all nodes, lines by pairing endpoint probabilities), as in ``eval homography``;
``ours@aliked-lightglue`` is the same file converted "on endpoints" into our network (the init of the
shipped weights): its point matches and scores equal ``lg-endpoints``' exactly, its line matches come
from the network's line head and differ.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import inspect
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from ..argtypes import count_arg
from .datasets import DATASETS, SYNTHETIC_DATASETS, DatasetNotFoundError, EvalPair, LineGT, load_dataset
from .metrics import APAccumulator
from .homography import gt_homography, keypoint_only, keypoint_rows_junction_gt
from .protocol import EvalUsageError, Method, add_scored_matches, check_names, extract_image, scaled_h, to_numpy
from .report import json_default

SUITE_DATASETS = ("evd", "oxford_affine", "line_matching_benchmark", "synthetic_large_scale",
                  "synthetic_large_rotation")
SUITE_METHODS = ("ours", "lg-endpoints", "lightglue", "nn")
BASE_METHODS = ("ours", "lg-endpoints", "lightglue", "nn", "lbd")
#: datasets the suite can run (homography or line GT; scannet_sample has neither)
ALLOWED_DATASETS = tuple(sorted(set(DATASETS) - {"scannet_sample"}))
REFERENCE = "lightglue"
COLLAPSE_MIN_CORRECT = 20
COLLAPSE_RATIO = 0.5
DEFAULT_N_PAIRS = 20
MAX_GIVEN_LINES = 1000  # line_matching_benchmark: the longest benchmark segments kept (as eval homography)


# ----------------------------------------------------------------------------- counting (pure functions)
def match_counts(pred: np.ndarray, gt: np.ndarray) -> Dict[str, int]:
    """Counts of one pair's predictions ``pred`` (``[N]``, index or -1) against GT labels ``gt``.

    ``returned`` = ``#(pred >= 0)``; ``judged`` = those whose GT is not ``-2`` (ignore);
    ``correct`` = ``#(pred >= 0 and pred == gt)``; ``positives`` = ``#(gt >= 0)``.
    """
    p, g = np.asarray(pred, np.int64).reshape(-1), np.asarray(gt, np.int64).reshape(-1)
    if p.shape != g.shape:
        raise ValueError(f"pred {p.shape} and gt {g.shape} differ in shape")
    pos = p >= 0
    return {"returned": int(pos.sum()), "judged": int((pos & (g != -2)).sum()),
            "correct": int((pos & (p == g)).sum()), "positives": int((g >= 0).sum())}


def precision(correct: int, judged: int) -> float:
    """``100 * correct / judged`` (NaN when nothing was judged)."""
    return 100.0 * correct / judged if judged > 0 else float("nan")


def collapsed(reference_correct: Sequence[int], method_correct: Sequence[int],
              min_correct: int = COLLAPSE_MIN_CORRECT, ratio: float = COLLAPSE_RATIO) -> List[int]:
    """Indices of the pairs where the reference has ``>= min_correct`` correct matches and the
    method fewer than ``ratio`` times as many (``method < ratio * reference``)."""
    r, m = np.asarray(reference_correct, np.float64), np.asarray(method_correct, np.float64)
    if r.shape != m.shape:
        raise ValueError(f"reference ({r.shape}) and method ({m.shape}) counts differ in length")
    return [int(i) for i in np.flatnonzero((r >= min_correct) & (m < ratio * r))]


def _sum_counts(rows: Sequence[Dict[str, int]]) -> Dict[str, Any]:
    out = {k: int(sum(r[k] for r in rows)) for k in ("returned", "judged", "correct", "positives")}
    out["precision"] = precision(out["correct"], out["judged"])
    out["pairs"] = len(rows)
    return out


# ----------------------------------------------------------------------------- methods
@dataclass(frozen=True)
class MethodSpec:
    """One column of the suite: ``label`` in the table, ``kind`` (a :data:`BASE_METHODS` name), and
    for ``ours`` the weights (None: the pipeline's default)."""

    label: str
    kind: str
    weights: Optional[str] = None
    #: matcher options of an ``ours`` (or LightGlue baseline) column (``(("depth_confidence", 0.95), ...)``)
    options: Tuple[Tuple[str, float], ...] = ()

    @property
    def points(self) -> bool:
        return self.kind != "lbd"

    @property
    def lines(self) -> bool:
        return self.kind != "lightglue"


#: matcher options an ``ours(...)`` column may set (float values; -1 switches depth / width off)
METHOD_OPTIONS = ("depth_confidence", "width_confidence", "filter_threshold")
_OPTION_ALIASES = {"depth": "depth_confidence", "width": "width_confidence", "threshold": "filter_threshold"}
#: the LightGlue baselines' options (e.g. ``lightglue(depth=0.95;width=0.99)``: kornia LightGlue at its own
#: adaptive defaults); lg-endpoints cannot prune (its line pairing needs the full assignment)
_BASELINE_OPTIONS = {"lightglue": ("depth_confidence", "width_confidence"), "lg-endpoints": ("depth_confidence",)}


def _split_methods(text: str) -> List[str]:
    """Split at commas outside parentheses: ``"ours(depth=0.9;width=-1),nn"`` -> 2 names."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [m.strip() for m in out if m.strip()]


def _parse_options(m: str) -> Tuple[str, Tuple[Tuple[str, float], ...]]:
    """``"ours@W(depth=0.95;width=0.99)"`` -> ``("ours@W", (("depth_confidence", 0.95), ...))``."""
    if "(" not in m:
        if ")" in m:
            raise EvalUsageError(f"method {m!r}: unbalanced parentheses")
        return m, ()
    if not m.endswith(")") or m.count("(") != 1 or m.count(")") != 1:
        raise EvalUsageError(f"method {m!r}: options go in one trailing '(key=value;...)'")
    base, body = m[:-1].split("(", 1)
    opts: Dict[str, float] = {}
    for item in [x.strip() for x in body.split(";") if x.strip()]:
        if "=" not in item:
            raise EvalUsageError(f"method {m!r}: option {item!r} is not key=value")
        k, v = (x.strip() for x in item.split("=", 1))
        k = _OPTION_ALIASES.get(k, k)
        if k not in METHOD_OPTIONS:
            raise EvalUsageError(f"method {m!r}: unknown option {k!r}; choose among {', '.join(METHOD_OPTIONS)} "
                                 f"(or {', '.join(_OPTION_ALIASES)})")
        try:
            opts[k] = float(v)
        except ValueError:
            raise EvalUsageError(f"method {m!r}: option {k} must be a number, got {v!r}") from None
        if not (opts[k] == -1 or 0 < opts[k] <= 1):
            raise EvalUsageError(f"method {m!r}: option {k} must be -1 (off) or in (0, 1], got {v}")
    if not opts:
        raise EvalUsageError(f"method {m!r}: empty options")
    return base.strip(), tuple(sorted(opts.items()))


def parse_methods(methods: Union[str, Sequence[str]]) -> List[MethodSpec]:
    """``"ours,lg-endpoints,ours@PATH"`` -> :class:`MethodSpec` list; ``ours@X`` is labelled
    ``ours@<registry name>`` or ``ours@<file name>``. ``ours`` and ``ours@X`` take matcher options
    in a trailing ``(key=value;...)`` (keys :data:`METHOD_OPTIONS`, or ``depth`` / ``width`` /
    ``threshold``), e.g. ``ours(depth=0.95;width=0.99)``; the label keeps them as written.
    Unknown names, options, missing weights and duplicate labels raise
    :class:`~lightgluestick.eval.protocol.EvalUsageError`."""
    from ..weights import REGISTRY, resolve

    if isinstance(methods, str):
        methods = _split_methods(methods)
    if not methods:
        raise EvalUsageError("no methods given")
    specs: List[MethodSpec] = []
    for m in methods:
        if not isinstance(m, str):
            raise TypeError(f"method names must be strings, got {type(m).__name__}")
        m_full = m.strip()
        m, options = _parse_options(m_full)
        if options and m in _BASELINE_OPTIONS:
            bad = [k for k, _ in options if k not in _BASELINE_OPTIONS[m]]
            if bad:
                raise EvalUsageError(f"method {m_full!r}: {m} takes only {', '.join(_BASELINE_OPTIONS[m])}, "
                                     f"not {', '.join(bad)}")
            specs.append(MethodSpec(m_full.replace(" ", ""), m, None, options))
            continue
        if options and not (m == "ours" or m.startswith("ours@")):
            raise EvalUsageError(f"method {m_full!r}: only ours, ours@WEIGHTS, lightglue and lg-endpoints take options")
        if options:
            w = m[len("ours@"):] if m.startswith("ours@") else None
            if w is not None:
                try:
                    resolve(w)
                except FileNotFoundError as e:
                    raise EvalUsageError(f"method {m_full!r}: {e}") from None
            specs.append(MethodSpec(m_full.replace(" ", ""), "ours", w, options))
            continue
        if m.startswith("ours@"):
            w = m[len("ours@"):]
            if not w:
                raise EvalUsageError("'ours@' needs weights: ours@REGISTRY_NAME or ours@PATH")
            try:
                resolve(w)
            except FileNotFoundError as e:
                raise EvalUsageError(f"method {m!r}: {e}") from None
            label = f"ours@{w}" if w in REGISTRY else f"ours@{Path(w).name}"
            specs.append(MethodSpec(label, "ours", w))
        elif m in BASE_METHODS:
            specs.append(MethodSpec(m, m))
        else:
            raise EvalUsageError(f"unknown method {m!r}; choose among {', '.join(BASE_METHODS)} or ours@WEIGHTS")
    labels = [s.label for s in specs]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise EvalUsageError(f"duplicate methods: {', '.join(dup)}")
    return specs


def check_datasets(datasets: Union[str, Sequence[str]]) -> Tuple[str, ...]:
    """Comma-separated or sequence of dataset names, each among :data:`ALLOWED_DATASETS`."""
    return check_names(datasets, ALLOWED_DATASETS, "dataset")


def _check_positive(name: str, v: Optional[int]) -> None:
    if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
        raise EvalUsageError(f"{name} must be a positive integer, got {v!r}")


def _file_info(weights: Union[str, Path]) -> Dict[str, Any]:
    from ..weights import REGISTRY, resolve

    path = resolve(weights)
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return {"name": str(weights) if str(weights) in REGISTRY else None, "file": path.name,
            "sha256": h.hexdigest()[:16]}


def build_suite_methods(specs: Sequence[MethodSpec], pipe, ours_weights: Any = None,
                        matcher_options: Optional[Dict[str, Any]] = None
                        ) -> Tuple[Dict[str, Method], Dict[str, Dict[str, Any]]]:
    """Callables of ``specs`` on ``pipe``'s device, and what each one runs (weights, thresholds).

    ``ours_weights``: what ``pipe`` was built with, for the record (None: the pipeline's default).
    ``matcher_options``: the matcher options the pipeline was given explicitly (``filter_threshold``,
    ``line_filter_threshold``); they apply to every ``ours@X`` too.

    ``ours@X`` is built as ``Pipeline(weights=X)`` builds its matcher, with the pipeline matcher's
    ``depth_confidence`` / ``width_confidence``: its filter thresholds are the checkpoint's own (the
    calibrated ones of ``train calibrate``, #11 item 4), unless ``matcher_options`` or the column's
    ``threshold=`` option set them. The LightGlue baselines get the pipeline matcher's
    ``filter_threshold`` as their point and line threshold.
    """
    from ..matching.baselines import NEEDS_IMAGES, build_baseline

    conf = pipe.matcher.conf
    th = float(conf.filter_threshold)
    fns: Dict[str, Method] = {}
    info: Dict[str, Dict[str, Any]] = {}
    for s in specs:
        if s.kind == "ours":
            if s.weights is None and not s.options:
                model = pipe.matcher
                info[s.label] = {"kind": "ours", **pipe_weights(pipe, ours_weights)}
            elif s.weights is None:
                # the pipeline's own network, other options: a copy, so the pipeline's matcher is untouched
                model = copy.deepcopy(pipe.matcher)
                for k, v in s.options:
                    setattr(model.conf, k, float(v))
                model = model.to(pipe.device).eval()
                info[s.label] = {"kind": "ours", **pipe_weights(pipe, ours_weights)}
            else:
                from ..matching import LightGlueStick

                # as Pipeline(weights=X) would: the session's depth / width, the checkpoint's thresholds
                # unless set explicitly
                explicit = {k: v for k, v in (matcher_options or {}).items()
                            if k in ("filter_threshold", "line_filter_threshold") and v is not None}
                kw = {"depth_confidence": conf.depth_confidence, "width_confidence": conf.width_confidence,
                      **explicit, **dict(s.options)}
                model = LightGlueStick(weights=s.weights, input_dim=pipe.frontend.descriptor_dim, **kw)
                model = model.to(pipe.device).eval()
                info[s.label] = {"kind": "ours", **_file_info(s.weights)}
            info[s.label]["filter_threshold"] = float(model.conf.filter_threshold)
            lth = model.conf.line_filter_threshold
            info[s.label]["line_filter_threshold"] = float(model.conf.filter_threshold if lth is None else lth)
            info[s.label]["depth_confidence"] = float(model.conf.depth_confidence)
            info[s.label]["width_confidence"] = float(model.conf.width_confidence)
            fns[s.label] = Method(s.label, model, False, pipe.device)
            continue
        kw: Dict[str, Any] = {}
        if s.kind in ("lg-endpoints", "lightglue"):
            kw = {"filter_threshold": th} if s.kind == "lightglue" else {"filter_threshold": th, "line_threshold": th}
            kw.update(dict(s.options))
        b = build_baseline(s.kind, **kw)
        if isinstance(b, torch.nn.Module):
            b = b.to(pipe.device).eval()
        info[s.label] = {"kind": s.kind, **kw}
        if s.kind in ("lg-endpoints", "lightglue"):
            info[s.label].update(_file_info(inspect.signature(type(b)).parameters["weights"].default))
        fns[s.label] = Method(s.label, b, s.kind in NEEDS_IMAGES, pipe.device)
    return fns, info


def method_radii(specs: Sequence[MethodSpec], fns: Dict[str, Method], pipe, radius_given: bool = False
                 ) -> Dict[str, float]:
    """The junction merge radius each method's wireframes are built with, as a user would get them:
    ``ours@W`` at the radius W was trained with (``trained_frontend``, as ``Pipeline(weights=W)`` does),
    every other method at the pipeline's; with ``radius_given`` (the suite's pipeline was given a radius)
    every method at the pipeline's."""
    from ..pipeline import trained_merge_radius

    out: Dict[str, float] = {}
    for s in specs:
        trained = trained_merge_radius(fns[s.label].fn) if s.kind == "ours" and s.weights is not None else None
        out[s.label] = float(pipe.merge_radius) if radius_given or trained is None else trained
    return out


def frontend_variants(pipe, radii) -> Dict[float, Any]:
    """``{radius: pipeline}``: ``pipe`` for its own radius (first), and for every other radius a pipeline
    with ``pipe``'s front-end settings but that merge radius (same matcher object; only its
    ``extract`` is used)."""
    import dataclasses

    from ..frontend import Frontend
    from ..pipeline import Pipeline

    out: Dict[float, Any] = {float(pipe.merge_radius): pipe}
    for r in sorted({float(x) for x in radii} - set(out)):
        fe = Frontend(dataclasses.replace(pipe.frontend.config, merge_radius=r))
        out[r] = Pipeline(fe, pipe.matcher)
    return out


def pipe_weights(pipe, weights: Any = None) -> Dict[str, Any]:
    """Registry name, file and hash of ``weights`` (None: the pipeline's default matcher weights)."""
    from ..pipeline import DEFAULT_WEIGHTS

    if isinstance(weights, dict):
        return {"name": None, "file": "<checkpoint dict>", "sha256": None}
    return _file_info(DEFAULT_WEIGHTS[pipe.features_name] if weights is None else weights)


# ----------------------------------------------------------------------------- the run
def _line_counts(lm: np.ndarray, ls: np.ndarray, im0, im1, given: Optional[LineGT], gt_lines: Optional[np.ndarray],
                 pool: APAccumulator) -> Optional[Dict[str, int]]:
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


class ImageCache:
    """Extract each image file once per dataset: ``get(source, segments)`` calls ``extract`` only the
    first time a file is asked for, and keeps the result only while later pairs still need it.

    ``sources``: every ``(image, segments)`` the dataset will ask for, in order (in-memory images are
    never cached: they are regenerated per pair). A file given with other segments is another entry.
    """

    def __init__(self, extract, sources: Sequence[Tuple[Any, Any]]):
        self.extract, self.calls = extract, 0
        self._left: Dict[Any, int] = {}
        for src, seg in sources:
            key = self._key(src, seg)
            if key is not None:
                self._left[key] = self._left.get(key, 0) + 1
        self._kept: Dict[Any, Any] = {}

    @staticmethod
    def _key(src: Any, seg: Any) -> Optional[Tuple[str, int]]:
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


def _load_pairs(name: str, root: Optional[Path], n_pairs: int, seed: int, max_pairs: Optional[int]) -> List[EvalPair]:
    kw: Dict[str, Any] = {"n_pairs": n_pairs, "seed": seed} if name in SYNTHETIC_DATASETS else {}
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
    methods: Union[str, Sequence[str]] = SUITE_METHODS,
    datasets: Union[str, Sequence[str]] = SUITE_DATASETS,
    out: Optional[Union[str, Path]] = None,
    root: Optional[Union[str, Path]] = None,
    n_pairs: int = DEFAULT_N_PAIRS,
    max_pairs: Optional[int] = None,
    seed: int = 0,
    pipeline_kwargs: Optional[Dict[str, Any]] = None,
    pipeline: Any = None,
    progress: bool = True,
) -> Dict[str, Any]:
    """Run the no-regression suite; return (and with ``out`` write) the results.

    Args:
        methods: method names (:data:`BASE_METHODS` or ``ours@WEIGHTS``), comma-separated or a list.
            ``lightglue`` is added (as the collapse reference) when missing.
        datasets: among :data:`ALLOWED_DATASETS` (default :data:`SUITE_DATASETS`).
        out: folder for ``suite.md`` and ``suite.json``.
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
    _check_positive("n_pairs", n_pairs)
    _check_positive("max_pairs", max_pairs)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise EvalUsageError(f"seed must be a non-negative integer, got {seed!r}")
    root_p = Path(root) if root is not None else None
    if root_p is not None and not root_p.is_dir():
        raise EvalUsageError(f"data root not found: {root_p}")
    loaded = {name: _load_pairs(name, root_p, n_pairs, seed, max_pairs) for name in names}

    if pipeline is None:
        from ..pipeline import Pipeline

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
        "synthetic": {"n_pairs": n_pairs, "seed": seed, "split": "auto (val.txt)"},
        "max_pairs": max_pairs,
        "device": str(pipe.device),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
    from tqdm.auto import tqdm

    from ..types import pair_inputs

    t_start, cpu_start = time.perf_counter(), time.process_time()
    results: Dict[str, Any] = {"task": "suite", "settings": settings, "datasets": {}}
    bar = tqdm(total=sum(len(p) for p in loaded.values()), desc="suite", disable=not progress)
    for name, pairs in loaded.items():
        bar.set_description(f"suite {name}")
        pools = {s.label: {k: APAccumulator() for k in ("points", "keypoints", "lines")} for s in specs}
        per_pair: List[Dict[str, Any]] = []

        def segments(p: EvalPair, i: int) -> Optional[np.ndarray]:
            g = p.gt_line_matches
            return None if g is None else (g.segments0 if i == 0 else g.segments1)

        sources = [(path, segments(p, i)) for p in pairs
                   for i, path in enumerate((p.image0_path, p.image1_path)) if path is not None]
        caches = {r: ImageCache(lambda src, seg, fp=fp: extract_image(fp, src, seg, MAX_GIVEN_LINES), sources)
                  for r, fp in pipes.items()}
        for pair in pairs:
            given = pair.gt_line_matches
            src0, src1 = pair.images()
            views: Dict[float, Dict[str, Any]] = {}
            stage_ms = {"extract": 0.0, "gt": 0.0}
            for r, cache in caches.items():  # the pipeline's front-end first, then the others (method_radii)
                t0 = time.perf_counter()
                v: Dict[str, Any] = {"im": (cache.get(src0, segments(pair, 0)), cache.get(src1, segments(pair, 1)))}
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
            row: Dict[str, Any] = {"name": pair.name, "nodes": [im0.wf.num_nodes, im1.wf.num_nodes],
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
                entry: Dict[str, Any] = {"ms": ms}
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
                row["methods"][s.label] = entry
            per_pair.append(row)
            bar.update(1)
        results["datasets"][name] = _dataset_summary(pairs, per_pair, pools, specs)
        results["datasets"][name]["images_extracted"] = sum(c.calls for c in caches.values())
    bar.close()
    settings["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    settings["process_cpu_s"] = round(time.process_time() - cpu_start, 1)
    results["markdown"] = format_suite(results)
    if out is not None:
        out_p = Path(out)
        out_p.mkdir(parents=True, exist_ok=True)
        (out_p / "suite.json").write_text(json.dumps(results, indent=1, default=json_default))
        (out_p / "suite.md").write_text(results["markdown"])
    return results


def _ap(pool: APAccumulator) -> Optional[float]:
    return float(pool.compute()["ap"]) if pool.num_pos else None


def _dataset_summary(pairs: Sequence[EvalPair], per_pair: List[Dict[str, Any]],
                     pools: Dict[str, Dict[str, APAccumulator]], specs: Sequence[MethodSpec]) -> Dict[str, Any]:
    with_points = [r for r in per_pair if "points" in r["methods"].get(REFERENCE, {})]
    ref = [r["methods"][REFERENCE]["keypoints"]["correct"] for r in with_points]
    out: Dict[str, Any] = {"num_pairs": len(pairs), "num_pairs_with_homography": len(with_points),
                           "extract_ms_mean": float(np.mean([r.get("stage_ms", {}).get("extract", np.nan) for r in per_pair])),
                           "methods": {}, "per_pair": per_pair}
    for s in specs:
        times = [r["methods"][s.label]["ms"] for r in per_pair]
        m: Dict[str, Any] = {"ms_mean": float(np.mean(times)), "ms_median": float(np.median(times))}
        layers = [r["methods"][s.label]["layers"] for r in per_pair if "layers" in r["methods"][s.label]]
        if layers:
            m["layers_mean"] = float(np.mean(layers))
            kept = [r["methods"][s.label]["node_layers"] for r in per_pair if "node_layers" in r["methods"][s.label]]
            m["node_layers_mean"] = float(np.mean(kept)) if kept else None
        for kind in ("points", "keypoints", "lines"):
            rows = [r["methods"][s.label][kind] for r in per_pair if kind in r["methods"][s.label]]
            if rows:
                m[kind] = {**_sum_counts(rows), "ap": _ap(pools[s.label][kind])}
        rows = [r["methods"][s.label]["keypoints_j"] for r in per_pair if "keypoints_j" in r["methods"][s.label]]
        if rows:  # counts only: the row labels depend on the prediction, so no AP
            m["keypoints_j"] = _sum_counts(rows)
        if s.points and with_points:
            mine = [r["methods"][s.label]["keypoints"]["correct"] for r in with_points]
            idx = collapsed(ref, mine)
            m["collapsed"] = len(idx)
            m["collapsed_pairs"] = [with_points[i]["name"] for i in idx]
        out["methods"][s.label] = m
    return out


# ----------------------------------------------------------------------------- table
def _f(v: Optional[float], digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def _counts_cell(c: Optional[Dict[str, Any]]) -> str:
    return f"{c['returned']} / {c['correct']} / {_f(c['precision'])}" if c else "–"


TABLE_HEAD = ("dataset", "method", "pairs", "point AP / kp AP", "kp returned / correct / P",
              "all-node returned / correct / P", "collapsed", "line AP", "line returned / correct / P",
              "matcher ms")


def format_suite(results: Dict[str, Any]) -> str:
    """The suite's markdown table (rows dataset x method) and its legend."""
    st = results["settings"]
    lines = ["| " + " | ".join(TABLE_HEAD) + " |", "|" + "---|" * len(TABLE_HEAD)]
    for name, d in results["datasets"].items():
        first = True
        for label, m in d["methods"].items():
            pairs = f"{d['num_pairs']}" + (f" ({d['num_pairs_with_homography']} H)"
                                           if d["num_pairs_with_homography"] != d["num_pairs"] else "")
            pts, kps, lns = m.get("points"), m.get("keypoints"), m.get("lines")
            ap = f"{_f(pts['ap'])} / {_f(kps['ap'])}" if pts and kps else "–"
            col = "ref" if label == REFERENCE else (str(m["collapsed"]) if "collapsed" in m else "–")
            cells = [name if first else "", label, pairs if first else "", ap, _counts_cell(kps), _counts_cell(pts), col,
                     _f(lns["ap"]) if lns else "–", _counts_cell(lns), _f(m["ms_mean"])]
            lines.append("| " + " | ".join(cells) + " |")
            first = False
    gt = st["point_gt_px"]
    col = st["collapse"]
    legend = (
        f"Pipeline defaults: {st['features']} {st['max_keypoints']} keypoints, {st['line_detector']} LSD "
        f"{st['max_lines']} lines, merge radius {st['merge_radius']:g} px, resize {st['resize']}, filter threshold "
        f"{st['filter_threshold']:g} (read from the pipeline's matcher; the LightGlue baselines use it too), "
        f"{st['torch_threads']} torch threads on {st['device']}. "
        "Counts are sums over the pairs; P = correct / judged (%), judged = returned minus the matches of "
        f"GT-ignored rows (points between {gt['positive']:g} and {gt['negative']:g} px, docs/reference.md §2.1, §3.2). "
        "kp: keypoints only (GT among keypoints, a keypoint matched to a junction is wrong; the comparison with "
        "LightGlue-ALIKED), all-node: junctions + keypoints. "
        f"collapsed: pairs where {col['reference']} has >= {col['min_reference_correct']} correct kp matches and "
        f"the method fewer than {col['ratio']:g}x as many. line_matching_benchmark: the benchmark's segments and GT "
        "groups (LSD; EDLines for leuven, ubc), points on its pairs with a homography (H). "
        "AP: pooled VOC AP (%). matcher ms: mean per pair of the matching call alone."
    )
    own = [f"{lab} at {info['merge_radius']:g} px" for lab, info in (st.get("methods") or {}).items()
           if info.get("merge_radius") is not None and info["merge_radius"] != st["merge_radius"]]
    if own:
        legend += (" Wireframes at the merge radius the weights were trained with (as Pipeline(weights=W) builds "
                   "them; its own keypoints, junctions and GT): " + ", ".join(own) + ".")
    table = "\n".join(lines) + "\n\n" + legend + "\n"
    gate_md = format_gate(results)
    return table + ("\n" + gate_md if gate_md else "")


# ----------------------------------------------------------------------------- the shipping gate
#: #11 item 6: a default matcher must, on every suite dataset, return >= 0.97x LightGlue-ALIKED's correct
#: point matches at a point precision at most 1 point lower, >= 1.2x LG+Endpoints' correct line matches at a
#: line precision at most 2 points lower, and no collapsed pair
GATE = {"point_ratio": 0.97, "point_precision_drop": 1.0, "line_ratio": 1.2, "line_precision_drop": 2.0}
GATE_LINE_REFERENCE = "lg-endpoints"
#: the two ways junction targets are counted: "keypoints" (kp, a keypoint matched to a junction is
#: wrong) and "keypoints_j" (kp+j, :func:`lightgluestick.eval.homography.keypoint_rows_junction_gt`)
GATE_POINT_COUNTS = ("keypoints", "keypoints_j")


def _ratio_delta(mine: Optional[Dict[str, Any]], ref: Optional[Dict[str, Any]]) -> Tuple[Optional[float], Optional[float]]:
    if not mine or not ref or not ref.get("correct"):
        return None, None
    dp = mine["precision"] - ref["precision"]
    return mine["correct"] / ref["correct"], (float(dp) if math.isfinite(dp) else None)


def gate(results: Dict[str, Any], method: str, points: str = "keypoints",
         line_reference: str = GATE_LINE_REFERENCE) -> Dict[str, Dict[str, Any]]:
    """The #11 shipping gate (:data:`GATE`) of ``method`` on every dataset of a suite result.

    Args:
        results: :func:`run_suite`'s result (or its ``suite.json``).
        method: the label of the column to judge.
        points: the point counts compared with LightGlue-ALIKED's keypoint counts, one of
            :data:`GATE_POINT_COUNTS` (LightGlue returns no junction, so its two counts are equal).
        line_reference: the line reference column (LG+Endpoints).

    Returns:
        ``{dataset: {"point_ratio", "point_precision_delta", "line_ratio", "line_precision_delta",
        "collapsed", "checks": {name: bool}, "passed": bool}}``; a check whose reference or counts are
        missing on a dataset (no homography, no line GT) is left out, a missing reference column
        raises ``ValueError``.
    """
    if points not in GATE_POINT_COUNTS:
        raise ValueError(f"points must be one of {GATE_POINT_COUNTS}, got {points!r}")
    out: Dict[str, Dict[str, Any]] = {}
    for name, d in results["datasets"].items():
        ms = d["methods"]
        for label in (method, REFERENCE, line_reference):
            if label not in ms:
                raise ValueError(f"gate: dataset {name!r} has no column {label!r} (columns: {', '.join(ms)})")
        m = ms[method]
        if "keypoints" in m and points not in m:
            raise ValueError(f"gate: dataset {name!r}, column {method!r} has no {points!r} counts (a suite result "
                             "from an older version): rerun the suite")
        pr, pd = _ratio_delta(m.get(points), ms[REFERENCE].get("keypoints"))
        lr, ld = _ratio_delta(m.get("lines"), ms[line_reference].get("lines"))
        checks: Dict[str, bool] = {}
        if pr is not None:
            checks["points"] = pr >= GATE["point_ratio"]
            checks["point_precision"] = pd is not None and pd >= -GATE["point_precision_drop"]
        if lr is not None:
            checks["lines"] = lr >= GATE["line_ratio"]
            checks["line_precision"] = ld is not None and ld >= -GATE["line_precision_drop"]
        if "collapsed" in m:
            checks["collapsed"] = m["collapsed"] == 0
        out[name] = {"point_ratio": pr, "point_precision_delta": pd, "line_ratio": lr, "line_precision_delta": ld,
                     "collapsed": m.get("collapsed"), "checks": checks, "passed": bool(checks) and all(checks.values())}
    return out


def _mark(v: Optional[float], ok: Optional[bool], fmt: str) -> str:
    if v is None:
        return "–"
    return format(v, fmt) + ("" if ok is None else (" ✔" if ok else " ✘"))


def format_gate(results: Dict[str, Any]) -> str:
    """Markdown gate tables of every ``ours`` column (empty when the reference columns are missing)."""
    cols = [lbl for lbl, info in results.get("settings", {}).get("methods", {}).items() if info.get("kind") == "ours"]
    first = next(iter(results["datasets"].values()), {"methods": {}})["methods"]
    if not cols or REFERENCE not in first or GATE_LINE_REFERENCE not in first:
        return ""
    g = GATE
    head = ("method", "dataset", "kp correct vs LG", "kp P − LG", "kp+j correct vs LG", "kp+j P − LG",
            "lines correct vs LG+E", "line P − LG+E", "collapsed", "passes (kp / kp+j)")
    out = [f"Gate (#11): points >= {g['point_ratio']:g}x LightGlue's correct keypoint matches at precision >= "
           f"−{g['point_precision_drop']:g}; lines >= {g['line_ratio']:g}x LG+Endpoints' correct matches at "
           f"precision >= −{g['line_precision_drop']:g}; no collapsed pair. kp: a keypoint matched to a junction is "
           "wrong; kp+j: a keypoint matched to a junction is judged by the all-node GT.", "",
           "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label in cols:
        strict = gate(results, label, "keypoints")
        try:
            loose = gate(results, label, "keypoints_j")
        except ValueError:  # an older result without kp+j counts
            loose = {k: {**v, "point_ratio": None, "point_precision_delta": None, "checks": {}, "passed": False}
                     for k, v in strict.items()}
        for name in strict:
            a, b = strict[name], loose[name]
            ca, cb = a["checks"], b["checks"]
            cells = [label, name,
                     _mark(a["point_ratio"], ca.get("points"), ".2f"), _mark(a["point_precision_delta"], ca.get("point_precision"), "+.1f"),
                     _mark(b["point_ratio"], cb.get("points"), ".2f"), _mark(b["point_precision_delta"], cb.get("point_precision"), "+.1f"),
                     _mark(a["line_ratio"], ca.get("lines"), ".2f"), _mark(a["line_precision_delta"], ca.get("line_precision"), "+.1f"),
                     "–" if a["collapsed"] is None else str(a["collapsed"]),
                     f"{'yes' if a['passed'] else 'no'} / {'yes' if b['passed'] else 'no'}"]
            out.append("| " + " | ".join(cells) + " |")
        verdict = [all(r["passed"] for r in x.values()) for x in (strict, loose)]
        out.append(f"| **{label}** | **every dataset** | | | | | | | | **{'yes' if verdict[0] else 'no'} / "
                   f"{'yes' if verdict[1] else 'no'}** |")
    return "\n".join(out) + "\n"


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
    p.add_argument("--device", default=None, help="cpu, cuda, ... (None: cuda if available)")
    p.add_argument("--max-keypoints", type=_positive_int("--max-keypoints"), default=None,
                   help="override the pipeline's default (for quick checks only; None: FrontendConfig's)")
    p.add_argument("--max-lines", type=_positive_int("--max-lines"), default=None,
                   help="override the pipeline's default (for quick checks only; None: FrontendConfig's)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _check_device(device: Optional[str]) -> None:
    if device is None:
        return
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise EvalUsageError(f"invalid --device {device!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise EvalUsageError(f"--device {device}: CUDA is not available on this machine")


def run(args: argparse.Namespace) -> int:
    """``lightgluestick eval suite``: the table on stdout, files in ``--out``; bad input raises ValueError."""
    pkw = {k: v for k, v in dict(max_keypoints=args.max_keypoints, max_lines=args.max_lines,
                                  device=args.device).items() if v is not None}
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
