"""Calibrated match thresholds: ``lightgluestick train calibrate``.

On validation pairs (a feature cache of ``lightgluestick train export``), the points' and the lines'
filter thresholds of a trained matcher are chosen **separately** as the smallest threshold of a grid
(default 0.05, 0.10, ..., 0.95) at which the matcher's precision is not below the precision of the
initialisation network (default ``aliked-lightglue-endpoints``) at the initialisation's own thresholds
(its stored ``filter_threshold`` / ``line_filter_threshold``). The thresholds are stored in the
checkpoint's config (``filter_threshold``, ``line_filter_threshold``), which
``LightGlueStick(weights=...)`` and ``Pipeline`` use by default.

The calibrated file also says at which wireframe merge radius it is to be run (``meta.frontend.merge_radius``,
which ``Pipeline(weights=...)`` uses by default, :func:`lightgluestick.pipeline.trained_merge_radius`):
by default the front-end's own (``FrontendConfig.merge_radius``, 3 px). That is the reference's rule,
train at 4 and run at 3 (docs/reference.md §1.3 training, §5.1 the demo): at 3 px the wireframe drops
fewer keypoints near segment endpoints, which are corners and match best, so the file keeps more correct
point matches than at its training radius.
``--merge-radius trained`` writes no entry, so the file runs at its training recipe's radius.

A match is what :func:`lightgluestick.matching.layers.filter_matches` returns: mutual nearest
neighbours with ``exp(score) > threshold``. Raising the threshold only removes matches, so one forward
pass per network at threshold 0 gives the matches of every threshold. Precision is counted as in
training validation (:class:`lightgluestick_lab.eval.metrics.APAccumulator`): matches of nodes whose label
is IGNORE (-2) are left out, a match is correct when it equals the GT label; for points, every node
(keypoints and junctions) counts.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["DEFAULT_GRID", "DEFAULT_INIT", "MatchRecord", "precision_at", "select_threshold", "collect_matches",
           "calibrate_thresholds", "write_calibrated", "add_arguments", "run"]

#: thresholds searched, ascending
DEFAULT_GRID: tuple[float, ...] = tuple(round(0.05 * k, 2) for k in range(1, 20))
#: the network whose precision is the bar (the package's default matcher, LightGlue-ALIKED on endpoints)
DEFAULT_INIT = "aliked-lightglue-endpoints"
_IGNORE = -2


class MatchRecord:
    """Scores and correctness of every candidate match (threshold 0) of one kind (points or lines).

    Attributes:
        scores: ``[M]`` float64 match scores (``exp`` of the log-assignment entry, in (0, 1]).
        correct: ``[M]`` bool, the match equals the GT label.
    """

    def __init__(self, scores: np.ndarray, correct: np.ndarray):
        self.scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        self.correct = np.asarray(correct, dtype=bool).reshape(-1)
        if self.scores.shape != self.correct.shape:
            raise ValueError(f"scores {self.scores.shape} and correct {self.correct.shape} differ in shape")
        if not np.all(np.isfinite(self.scores)):
            raise ValueError("match scores must be finite")

    def __len__(self) -> int:
        return int(self.scores.size)


def precision_at(scores: np.ndarray, correct: np.ndarray, threshold: float) -> tuple[float, int, int]:
    """``(precision, matches, correct matches)`` of the matches with ``score > threshold`` (strict, as the
    matcher's filter); precision is NaN without a match."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    c = np.asarray(correct, dtype=bool).reshape(-1)
    if s.shape != c.shape:
        raise ValueError(f"scores {s.shape} and correct {c.shape} differ in shape")
    keep = s > float(threshold)
    n, tp = int(keep.sum()), int(c[keep].sum())
    return (tp / n if n else float("nan")), n, tp


def _check_grid(grid: Sequence[float]) -> tuple[float, ...]:
    try:
        g = tuple(float(v) for v in grid)
    except (TypeError, ValueError):
        raise ValueError(f"grid must be a sequence of thresholds, got {grid!r}") from None
    if not g or any(not (0.0 <= v < 1.0) for v in g):
        raise ValueError(f"grid thresholds must be in [0, 1), got {list(g)}")
    return tuple(sorted(set(g)))


def select_threshold(scores: np.ndarray, correct: np.ndarray, target: float,
                     grid: Sequence[float] = DEFAULT_GRID) -> dict[str, Any]:
    """The smallest threshold of ``grid`` whose precision (:func:`precision_at`) is at least ``target``.

    Thresholds without any match do not qualify. When none qualifies, the threshold of the highest
    precision is returned (the smallest such) with ``met`` False.

    Returns:
        ``threshold``, ``precision``, ``matches``, ``correct``, ``met`` (bool) and ``target``.
    """
    if not (isinstance(target, (int, float)) and math.isfinite(target) and 0.0 <= target <= 1.0):
        raise ValueError(f"target precision must be in [0, 1], got {target!r}")
    g = _check_grid(grid)
    rows = [(t, *precision_at(scores, correct, t)) for t in g]
    for t, p, n, tp in rows:
        if n > 0 and p >= target:
            return {"threshold": t, "precision": p, "matches": n, "correct": tp, "met": True, "target": float(target)}
    valid = [r for r in rows if r[2] > 0]
    if not valid:
        t = g[-1]
        return {"threshold": t, "precision": float("nan"), "matches": 0, "correct": 0, "met": False,
                "target": float(target)}
    best = max(valid, key=lambda r: (r[1], -r[0]))
    return {"threshold": best[0], "precision": best[1], "matches": best[2], "correct": best[3], "met": False,
            "target": float(target)}


def _records(pred_m0: torch.Tensor, pred_s0: torch.Tensor, gt0: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    p, s, g = pred_m0.reshape(-1).cpu(), pred_s0.reshape(-1).float().cpu(), gt0.reshape(-1).cpu()
    keep = (p >= 0) & (g != _IGNORE)
    return s[keep].double().numpy(), (p[keep] == g[keep]).numpy()


@torch.no_grad()
def collect_matches(model: torch.nn.Module, dataset, batch_size: int = 4, device: str | torch.device = "cpu",
                    max_pairs: int | None = None, progress: bool = True) -> dict[str, MatchRecord]:
    """Every candidate match of ``model`` on ``dataset`` (threshold 0: its filter thresholds are set to 0
    for the pass and restored after).

    Args:
        model: a LightGlueStick (its ``conf.filter_threshold`` / ``line_filter_threshold`` are used).
        dataset: training examples with GT (:class:`~lightgluestick_lab.train.cache.CachedPairs`).
        max_pairs: use only the first pairs.

    Returns:
        ``{"point": MatchRecord, "line": MatchRecord}``.
    """
    from torch.utils.data import DataLoader

    from .examples import collate, to_device

    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
    n = len(dataset) if max_pairs is None else min(len(dataset), int(max_pairs))
    if n < 1:
        raise ValueError("no validation pairs to calibrate on")
    conf = model.conf
    saved = (conf.filter_threshold, conf.line_filter_threshold)
    was_training = model.training
    model.eval()
    conf.filter_threshold, conf.line_filter_threshold = 0.0, 0.0
    out: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {"point": [], "line": []}
    loader = DataLoader(torch.utils.data.Subset(dataset, range(n)), batch_size=batch_size, collate_fn=collate)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="calibrate", unit="pair", leave=False)
    try:
        for batch in loader:
            batch = to_device(batch, device)
            pred = model(batch)
            out["point"].append(_records(pred["matches0"], pred["matching_scores0"], batch["gt_matches0"]))
            out["line"].append(_records(pred["line_matches0"], pred["line_matching_scores0"], batch["gt_line_matches0"]))
            if bar is not None:
                bar.update(int(batch["keypoints0"].shape[0]))
    finally:
        conf.filter_threshold, conf.line_filter_threshold = saved
        model.train(was_training)
        if bar is not None:
            bar.close()
    return {k: MatchRecord(np.concatenate([a for a, _ in v]), np.concatenate([b for _, b in v])) for k, v in out.items()}


def _thresholds(model: torch.nn.Module) -> dict[str, float]:
    c = model.conf
    return {"point": float(c.filter_threshold),
            "line": float(c.filter_threshold if c.line_filter_threshold is None else c.line_filter_threshold)}


def calibrate_thresholds(weights: Any, dataset, init: Any = DEFAULT_INIT, grid: Sequence[float] = DEFAULT_GRID,
                         batch_size: int = 4, device: str | torch.device = "cpu",
                         max_pairs: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Choose the point and line thresholds of ``weights`` on ``dataset`` (the module docstring's rule).

    Args:
        weights: the matcher to calibrate: a LightGlueStick module, a path or a registry name.
        dataset: validation pairs with GT (e.g. ``CachedPairs(val_cache)``).
        init: the reference network (module, path or name); its precision at its own thresholds is the bar.
        grid: thresholds searched (each in [0, 1)).

    Returns:
        ``{"point": {...}, "line": {...}, "init": {"point": {...}, "line": {...}}, "grid": [...],
        "pairs": P}``; each entry of ``point`` / ``line`` is :func:`select_threshold`'s dict, each of
        ``init`` has the reference's ``threshold``, ``precision``, ``matches``, ``correct``.
    """
    from lightgluestick.matching import LightGlueStick

    g = _check_grid(grid)
    nets = []
    for w in (weights, init):
        m = w if isinstance(w, torch.nn.Module) else LightGlueStick(weights=w)
        nets.append(m.to(device))
    model, ref = nets
    n = len(dataset) if max_pairs is None else min(len(dataset), int(max_pairs))
    rec_ref = collect_matches(ref, dataset, batch_size, device, n, progress)
    rec = collect_matches(model, dataset, batch_size, device, n, progress)
    ref_th = _thresholds(ref)
    result: dict[str, Any] = {"grid": list(g), "pairs": int(n), "init": {}}
    for kind in ("point", "line"):
        p, m, tp = precision_at(rec_ref[kind].scores, rec_ref[kind].correct, ref_th[kind])
        if m == 0:
            raise ValueError(f"the initialisation gives no {kind} match on the validation pairs: no precision to "
                             f"compare with")
        result["init"][kind] = {"threshold": ref_th[kind], "precision": p, "matches": m, "correct": tp}
        result[kind] = select_threshold(rec[kind].scores, rec[kind].correct, p, g)
    return result


def write_calibrated(weights: str | Path, out: str | Path, point_threshold: float,
                     line_threshold: float, meta: dict[str, Any] | None = None,
                     merge_radius: float | None = None) -> Path:
    """Write ``weights`` to ``out`` (our checkpoint format) with the thresholds in its config.

    The parameters are stored as they were read: float16 when the source is one of our float16 files
    (a lossless round trip), float32 otherwise. The source's meta entries are kept and ``meta`` added
    (e.g. ``{"calibration": ...}``). ``merge_radius`` (px, > 0), when given, is stored as
    ``meta["frontend"]["merge_radius"]``: the radius ``Pipeline(weights=out)`` builds wireframes at,
    whatever the training recipe's was; None keeps the source's entry. ``out`` must differ from ``weights``."""
    from lightgluestick.frontend import FrontendConfig
    from lightgluestick.matching import LightGlueStick
    from lightgluestick.matching.checkpoints import read_checkpoint, save_checkpoint

    for name, v in (("point_threshold", point_threshold), ("line_threshold", line_threshold)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) < 1.0:
            raise ValueError(f"{name} must be in [0, 1), got {v!r}")
    if merge_radius is not None:
        FrontendConfig(merge_radius=merge_radius).validate()  # the front-end's own rule and message
    src, dst = Path(str(weights)), Path(str(out))
    if src.exists() and dst.exists() and src.resolve() == dst.resolve():
        raise ValueError(f"--out '{dst}' is the input weights file: write the calibrated file elsewhere")
    if dst.is_dir():
        raise ValueError(f"--out '{dst}' is a folder: give a file name (.pth)")
    try:
        record = read_checkpoint(weights)
        old_meta, half = dict(record.get("meta") or {}), (record.get("meta") or {}).get("storage") == "float16"
    except (ValueError, OSError):
        old_meta, half = {}, False
    model = LightGlueStick(weights=weights, filter_threshold=float(point_threshold), line_filter_threshold=float(line_threshold))
    dst.parent.mkdir(parents=True, exist_ok=True)
    old_meta.pop("storage", None)
    old_meta.pop("lightgluestick_version", None)
    new_meta = {**old_meta, **dict(meta or {})}
    if merge_radius is not None:
        new_meta["frontend"] = {**dict(new_meta.get("frontend") or {}), "merge_radius": float(merge_radius)}
    return save_checkpoint(model, dst, meta=new_meta, half=half)


# ------------------------------------------------------------------------------------------ CLI
def _grid_arg(text: str) -> tuple[float, ...]:
    """``LO:HI:STEP`` or a comma list."""
    try:
        if ":" in text:
            lo, hi, step = (float(v) for v in text.split(":"))
            if step <= 0 or hi < lo:
                raise ValueError
            k = int(math.floor((hi - lo) / step + 1e-9))
            return tuple(round(lo + i * step, 6) for i in range(k + 1))
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--grid must be LO:HI:STEP or a comma list of thresholds, got {text!r}") from None


def _radius_arg(text: str) -> float | None:
    """``trained`` (None: no entry) or a positive number of pixels."""
    if text.strip().lower() == "trained":
        return None
    try:
        r = float(text)
    except ValueError:
        r = float("nan")
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"--merge-radius must be a positive number of pixels or 'trained', got {text!r}")
    return r


def add_arguments(p: argparse.ArgumentParser) -> None:
    from lightgluestick.frontend import FrontendConfig
    from lightgluestick.options import add_device

    default_radius = FrontendConfig().merge_radius
    p.add_argument("--weights", required=True, help="the matcher to calibrate: a weights file, a registry name, or a training checkpoint (last.pt / best.pt of train fit)")
    p.add_argument("--cache", default=None, help="validation feature cache (.h5 of 'train export'); default: the "
                                                 "recipe's val_cache")
    p.add_argument("--recipe", default="cpu", help="recipe naming the validation cache")
    p.add_argument("--init", default=DEFAULT_INIT, help="the reference network whose precision is the bar")
    p.add_argument("--out", default=None, help="write the calibrated checkpoint here (default: only print)")
    p.add_argument("--merge-radius", default=f"{default_radius:g}",
                   help="wireframe merge radius (px) the written file is run at (its meta.frontend; the "
                        "Pipeline's default, the reference's inference radius), or 'trained' for the radius "
                        "of its training recipe")
    p.add_argument("--grid", default="0.05:0.95:0.05", help="thresholds searched: LO:HI:STEP or a comma list")
    p.add_argument("--max-pairs", type=int, default=None, help="use only the first N validation pairs")
    p.add_argument("--batch-size", type=int, default=4, help="validation pairs per matcher call")
    add_device(p, "cpu")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    """Calibrate, print one table, and write ``--out`` when given. Raises ``ValueError`` for bad input."""
    from lightgluestick.matching.checkpoints import read_checkpoint

    from .checkpoint import is_train_checkpoint, weights_from_train_checkpoint
    from .config import load_config
    from .dataset import CachedPairs

    if args.max_pairs is not None and args.max_pairs < 1:
        raise ValueError(f"--max-pairs must be positive, got {args.max_pairs}")
    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be positive, got {args.threads}")
        torch.set_num_threads(args.threads)
    grid = _grid_arg(args.grid)
    radius = _radius_arg(str(args.merge_radius))  # checked before any work
    cache = args.cache
    if cache is None:
        cache = load_config(args.recipe).val_cache
        if cache is None:
            raise ValueError(f"recipe {args.recipe!r} names no val_cache: give --cache")
    if args.out is not None and Path(args.out).is_dir():
        raise ValueError(f"--out '{args.out}' is a folder: give a file name (.pth)")
    ds = CachedPairs(cache)
    with tempfile.TemporaryDirectory() as tmp:
        weights = args.weights
        if is_train_checkpoint(str(weights)):  # last.pt / best.pt of a run: its model, as best_weights.pth
            weights = str(weights_from_train_checkpoint(weights, Path(tmp) / "weights.pth"))
            print(f"'{args.weights}' is a training checkpoint (step {read_checkpoint(weights)['meta']['step']}): "
                  "calibrating its model")
        return _calibrate_and_report(args, weights, ds, cache, grid, radius)


def _calibrate_and_report(args: argparse.Namespace, weights: str, ds: Any, cache: Any, grid: tuple[float, ...],
                          radius: float | None) -> int:
    res = calibrate_thresholds(weights, ds, args.init, grid, args.batch_size, args.device, args.max_pairs,
                               progress=not args.no_progress)
    print(f"calibrated on {res['pairs']} validation pairs of '{cache}' (grid {grid[0]:g}..{grid[-1]:g}, "
          f"{len(grid)} thresholds)")
    print("| matches | init threshold | init precision % | chosen threshold | precision % | matches | met |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for kind in ("point", "line"):
        i, r = res["init"][kind], res[kind]
        print(f"| {kind} | {i['threshold']:g} | {100 * i['precision']:.2f} | {r['threshold']:g} | "
              f"{100 * r['precision']:.2f} | {r['matches']} | {'yes' if r['met'] else 'no'} |")
    if args.out is not None:
        meta = {"calibration": {"cache": str(cache), "init": str(args.init), "pairs": res["pairs"], "grid": list(grid),
                                "point": res["point"], "line": res["line"], "init_precision": res["init"]}}
        path = write_calibrated(weights, args.out, res["point"]["threshold"], res["line"]["threshold"], meta,
                                merge_radius=radius)
        at = "its training recipe's merge radius" if radius is None else f"merge radius {radius:g} px"
        print(f"wrote '{path}' (filter_threshold {res['point']['threshold']:g}, "
              f"line_filter_threshold {res['line']['threshold']:g}, run at {at})")
    return 0
