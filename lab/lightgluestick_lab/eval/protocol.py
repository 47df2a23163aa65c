"""What the evaluations share: method names, extraction of the evaluated images, methods,
pair loading, pooled statistics, RANSAC and the front-end options of the commands.

* Every image is processed once by one :class:`~lightgluestick.pipeline.Pipeline` (keypoints, LSD
  segments, wireframe), so **every method sees identical detections**; the methods differ only in
  the matching step (``"ours"`` = the pipeline's LightGlueStick, the baselines of
  :mod:`lightgluestick_lab.baselines`).
* :func:`extract_image` with given segments (line_matching_benchmark) builds the wireframe from them.
* Matcher time: median ms per pair of the matching call alone (CUDA synchronised), :class:`Method`.

The evaluations themselves: :mod:`.homography`, :mod:`.pose`; their tables and files: :mod:`.report`.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .datasets import DATASETS, DatasetNotFoundError, EvalPair, load_dataset
from .metrics import APAccumulator, error_auc

METHODS = ("ours", "lg-endpoints", "lightglue", "nn", "lbd")
def _default_methods() -> tuple:
    """The methods ``eval homography`` / ``eval pose`` run when none are named: LBD only where the installed
    OpenCV has its contrib module (the package's own ``opencv-python`` does not; docs/integrations.md)."""
    from lightgluestick_lab.baselines import lbd_available

    return ("ours", "lg-endpoints", "nn") + (("lbd",) if lbd_available() else ())


DEFAULT_METHODS = _default_methods()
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


def summarise(acc: APAccumulator) -> dict[str, float]:
    r = acc.compute()
    return {"precision": r["precision"], "recall": r["recall"], "ap": r["ap"],
            "num_predicted": r["num_pred"], "num_correct": r["num_tp"], "num_positives": r["num_pos"]}


def auc_percent(errors: Sequence[float], thresholds: Sequence[float]) -> list[float]:
    out = error_auc(errors, thresholds)
    return [100.0 * out[f"auc@{float(t):g}"] for t in thresholds]

# ----------------------------------------------------------------------------- extraction
@dataclass
class EvalImage:
    tensor: torch.Tensor  # [C, H, W] float in [0, 1], in the pipeline's (possibly resized) frame
    size: tuple[int, int]  # (W, H) as loaded
    wf: Any  # Wireframe, in the pipeline's (possibly resized) frame
    scale: tuple[float, float]  # wireframe px per loaded px (x, y)
    bench_index: np.ndarray | None = None  # wireframe line -> row of the benchmark's segments


def _scale_of(wf, size: tuple[int, int]) -> tuple[float, float]:
    w, h = wf.image_size
    return float(w) / size[0], float(h) / size[1]


def extract_image(pipe, image: Any, segments: np.ndarray | None = None, max_given_lines: int | None = 1000) -> EvalImage:
    """Wireframe of one image with the pipeline; with ``segments`` (``[L, 2, 2]``) use those lines."""
    from lightgluestick.io import load_image, resize_image

    tensor, size = load_image(image)
    frame, _ = resize_image(tensor, getattr(pipe, "resize", None))  # what the pipeline sees
    if segments is None:
        wf = pipe.extract(frame)
        return EvalImage(frame, size, wf, _scale_of(wf, size))
    from lightgluestick.lines import assemble_wireframe, merge_endpoints
    from lightgluestick.lines.lsd import lines_from_segments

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
    return EvalImage(frame, size, wf, (sx, sy), bench)


def scale_matrix(s: tuple[float, float]) -> np.ndarray:
    """``[3, 3]`` map from loaded pixels to resized pixels, pixel centres at integers:
    ``x_new = (x_old + 0.5) * s - 0.5`` (the inverse of :func:`lightgluestick.io.unscale_points`)."""
    sx, sy = s
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def scaled_h(H: np.ndarray, s0: tuple[float, float], s1: tuple[float, float]) -> np.ndarray:
    """H in loaded pixels -> H between the two wireframe frames."""
    if tuple(s0) == (1.0, 1.0) and tuple(s1) == (1.0, 1.0):
        return H
    Hs = scale_matrix(s1) @ H @ np.linalg.inv(scale_matrix(s0))
    return Hs / Hs[2, 2]

# ----------------------------------------------------------------------------- methods
class Method:
    def __init__(self, name: str, fn: Callable, needs_images: bool, device: torch.device):
        self.name, self.fn, self.needs_images, self.device = name, fn, needs_images, device

    def __call__(self, data: dict[str, Any], im0: EvalImage, im1: EvalImage) -> tuple[dict[str, Any], float]:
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


def check_names(value: str | Sequence[str], allowed: Sequence[str], what: str) -> tuple[str, ...]:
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


def check_methods(methods: str | Sequence[str]) -> tuple[str, ...]:
    return check_names(methods, METHODS, "method")


def build_methods(methods: Sequence[str], pipe, baseline_kwargs: dict[str, dict[str, Any]] | None = None
                  ) -> dict[str, Method]:
    """The callables of ``methods`` (``"ours"`` = ``pipe.matcher``), on the pipeline's device."""
    from lightgluestick_lab.baselines import NEEDS_IMAGES, build_baseline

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


def build_pipeline(pipeline_kwargs: dict[str, Any] | None):
    """A :class:`~lightgluestick.pipeline.Pipeline` with ``pipeline_kwargs`` (its own defaults otherwise)."""
    from lightgluestick.pipeline import Pipeline

    return Pipeline(**(pipeline_kwargs or {}))


def load_pairs(dataset: str | Sequence[EvalPair], root, dataset_kwargs, max_pairs) -> tuple[str, list[EvalPair]]:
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


def matched_indices(m0: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    m = m0.reshape(-1).cpu().numpy()
    i = np.flatnonzero(m >= 0)
    return i, m[i]


def ransac_homography(kind: str, out, im0: EvalImage, im1: EvalImage, threshold: float, seed: int):
    from lightgluestick.geometry import estimate_homography

    p0 = p1 = l0 = l1 = None
    if kind in ("points", "points+lines") and "matches0" in out:
        i, j = matched_indices(out["matches0"])
        if len(i):
            p0, p1 = to_numpy(im0.wf.nodes)[i], to_numpy(im1.wf.nodes)[j]
    if kind in ("lines", "points+lines") and "line_matches0" in out:
        i, j = matched_indices(out["line_matches0"])
        if len(i):
            l0, l1 = to_numpy(im0.wf.orig_lines)[i], to_numpy(im1.wf.orig_lines)[j]
    if p0 is None and l0 is None:
        return None, {}
    try:
        return estimate_homography(p0, p1, l0, l1, threshold=threshold, seed=seed)
    except (ValueError, np.linalg.LinAlgError) as e:  # counted as a failure, reported in "warnings"
        return None, {"error": f"{type(e).__name__}: {e}"}

AUC_THRESHOLDS = (1.0, 3.0, 5.0)
POSE_THRESHOLDS = (5.0, 10.0, 20.0)
def pipeline_config(pipe, kwargs) -> dict[str, Any]:
    cfg = {k: v for k, v in (kwargs or {}).items() if isinstance(v, (int, float, str, type(None)))}
    cfg.update(features=getattr(pipe, "features_name", None), max_lines=getattr(pipe, "max_lines", None),
               device=str(getattr(pipe, "device", "")))
    return cfg



# ----------------------------------------------------------------------------- command-line options
def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    """Front-end and matcher options of ``eval homography`` / ``eval pose``; defaults from
    :class:`~lightgluestick.frontend.FrontendConfig` (one place), the options from :mod:`lightgluestick.options`."""
    from lightgluestick import options
    from lightgluestick.frontend import FrontendConfig

    d = FrontendConfig()
    options.add_weights(p, "matcher weights of 'ours'")
    options.add_features(p, d.features)
    options.add_lines(p, d.lines)
    options.add_max_keypoints(p, d.max_keypoints)
    options.add_max_lines(p, d.max_lines)
    options.add_resize(p, d.resize)
    options.add_device(p, d.device)


def default_of(fn: Callable, name: str) -> Any:
    """The default of parameter ``name`` of ``fn``: the command-line defaults of the evaluations are read
    from their functions' signatures (one place)."""
    import inspect

    return inspect.signature(fn).parameters[name].default


def pipeline_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The :class:`~lightgluestick.pipeline.Pipeline` options of :func:`add_pipeline_arguments`' values
    (None entries left out, so the pipeline's defaults apply, except the limits: ``--max-keypoints -1`` is None,
    no limit)."""
    kw = dict(features=args.features, lines=args.lines, resize=args.resize, device=args.device, weights=args.weights)
    return {**{k: v for k, v in kw.items() if v is not None},
            "max_keypoints": args.max_keypoints, "max_lines": args.max_lines}


__all__ = ["METHODS", "DEFAULT_METHODS", "POINT_METHODS", "LINE_METHODS", "RANSAC_KINDS", "HOMOGRAPHY_DATASETS",
           "AUC_THRESHOLDS", "POSE_THRESHOLDS", "EvalUsageError", "EvalImage", "extract_image", "scale_matrix",
           "scaled_h", "Method", "check_names", "check_methods", "build_methods", "build_pipeline", "load_pairs",
           "to_numpy", "matched_indices", "ransac_homography", "add_scored_matches", "summarise", "auc_percent",
           "pipeline_config", "add_pipeline_arguments", "pipeline_kwargs", "default_of"]
