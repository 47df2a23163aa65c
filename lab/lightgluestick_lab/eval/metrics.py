"""Matching and geometry metrics (``docs/reference.md`` §3).

* :func:`match_precision_recall`: precision / recall of predicted matches against GT labels.
* :class:`APAccumulator` / :func:`average_precision`: pooled VOC "all-points" AP over a dataset,
  ranked by match score (GF ``eval/utils.py`` ``get_tp_fp_pts`` / ``AP`` / ``aggregate_pr_results``,
  §3.2), with the precision-recall curve for plots.
* :func:`error_auc`: GF ``cal_error_auc`` (§3.1); :func:`homography_auc` (corner error, 1/3/5 px)
  and :func:`pose_auc` (5/10/20 degrees) use it; :func:`pose_error` = max(t_err, R_err) (§3.3).

Labels follow :mod:`lightgluestick_lab.gt`: index ``>= 0``, ``-1`` unmatched, ``-2`` ignore (GT only).
Inputs may be torch tensors (any device) or numpy arrays; results are Python floats / numpy arrays.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import torch

from lightgluestick.geometry.homography import corner_error
from lightgluestick.geometry.pose import relative_pose_error

__all__ = [
    "match_precision_recall",
    "APAccumulator",
    "average_precision",
    "error_auc",
    "homography_auc",
    "pose_error",
    "pose_auc",
]

ArrayLike = np.ndarray | torch.Tensor | Sequence[float]

_IGNORE = -2  # lightgluestick_lab.gt.IGNORE (eval may import gt, but keep the metric self-contained)
_UNMATCHED = -1


def to_numpy(x, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    if isinstance(x, np.ndarray):
        return x
    try:
        return np.asarray(x)
    except Exception as e:  # pragma: no cover - numpy accepts almost anything
        raise TypeError(f"{name} must be an array or tensor, got {type(x).__name__}") from e


def _labels(x, name: str, min_value: int) -> np.ndarray:
    a = to_numpy(x, name)
    if a.dtype == bool or not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"{name} must hold integer match indices, got dtype {a.dtype}")
    if a.size and a.min() < min_value:
        raise ValueError(f"{name} has values < {min_value} (labels: index >= 0, -1 unmatched"
                         + (", -2 ignore)" if min_value == _IGNORE else "; -2 is for GT only)"))
    return a.astype(np.int64)


def _pair(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    p = _labels(pred, "pred_matches0", _UNMATCHED)
    g = _labels(gt, "gt_matches0", _IGNORE)
    if p.shape != g.shape:
        raise ValueError(f"pred_matches0 {list(p.shape)} and gt_matches0 {list(g.shape)} differ in shape")
    if p.ndim not in (1, 2):
        raise ValueError(f"matches must be [N] or [B, N], got shape {list(p.shape)}")
    return p, g


def match_precision_recall(pred_matches0, gt_matches0):
    """Precision and recall of predicted matches of image 0 (in [0, 1]).

    Entries whose GT is ``-2`` (ignore) are dropped. Then
    ``precision = TP / #(pred >= 0)`` and ``recall = TP / #(gt >= 0)``, with
    ``TP = #(pred >= 0 and pred == gt)``; a 0/0 gives NaN.

    Args:
        pred_matches0: ``[N]`` (or ``[B, N]``) int, index into image 1 or -1.
        gt_matches0: same shape, GT labels (index, -1, -2).

    Returns:
        ``(precision, recall)``: floats for ``[N]`` inputs, numpy arrays ``[B]`` for ``[B, N]``.
    """
    p, g = _pair(pred_matches0, gt_matches0)
    keep = g != _IGNORE
    pred_pos = (p >= 0) & keep
    tp = (pred_pos & (p == g)).sum(-1)
    n_pred = pred_pos.sum(-1)
    n_gt = ((g >= 0) & keep).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        precision = np.where(n_pred > 0, tp / np.maximum(n_pred, 1), np.nan)
        recall = np.where(n_gt > 0, tp / np.maximum(n_gt, 1), np.nan)
    if p.ndim == 1:
        return float(precision), float(recall)
    return precision.astype(np.float64), recall.astype(np.float64)


def _voc_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC "all-points" AP (GF ``eval/utils.py`` ``AP``): pad recall with 0 / 1 and precision with
    0 / 0, take the non-increasing envelope from the right, sum Δrecall · precision over the
    points where recall changes. Inputs in [0, 1]; the result too."""
    r = np.concatenate(([0.0], recall, [1.0]))
    p = np.concatenate(([0.0], precision, [0.0]))
    p = np.maximum.accumulate(p[::-1])[::-1]
    i = np.nonzero(r[1:] != r[:-1])[0]
    return float(np.sum((r[i + 1] - r[i]) * p[i + 1]))


class APAccumulator:
    """Pooled match AP over a dataset (§3.2).

    Per pair, :meth:`add` drops the entries whose GT is -2, counts the GT positives
    (``gt >= 0``), and keeps each predicted match (``pred >= 0``) with its score as a true
    positive (``pred == gt``) or a false positive (everything else, including ``gt == -1``).
    :meth:`compute` ranks all kept matches of all pairs by score (descending, ties in the order
    they were added) and integrates the precision-recall curve.

    Example::

        acc = APAccumulator()
        for pred, gt in pairs:
            acc.add(pred["matches0"], pred["matching_scores0"], gt["matches0"])
        acc.compute()["ap"]
    """

    def __init__(self) -> None:
        self._tp: list[np.ndarray] = []
        self._scores: list[np.ndarray] = []
        self.num_pos = 0
        self.num_pairs = 0

    def add(self, pred_matches0, scores0, gt_matches0) -> None:
        """Add one pair (``[N]`` arrays) or a batch of pairs (``[B, N]``).

        Args:
            pred_matches0: int, predicted index into image 1 or -1.
            scores0: float match scores (higher = more confident); must be finite where
                ``pred_matches0 >= 0``.
            gt_matches0: int GT labels (index, -1, -2).
        """
        p, g = _pair(pred_matches0, gt_matches0)
        s = to_numpy(scores0, "scores0")
        if s.shape != p.shape:
            raise ValueError(f"scores0 {list(s.shape)} and pred_matches0 {list(p.shape)} differ in shape")
        if not (np.issubdtype(s.dtype, np.floating) or np.issubdtype(s.dtype, np.integer)):
            raise TypeError(f"scores0 must be numeric, got dtype {s.dtype}")
        n_pairs = 1 if p.ndim == 1 else int(p.shape[0])
        p, g, s = p.reshape(-1), g.reshape(-1), s.reshape(-1).astype(np.float64)
        keep = g != _IGNORE
        p, g, s = p[keep], g[keep], s[keep]
        pos = p >= 0
        if not np.isfinite(s[pos]).all():
            raise ValueError("scores0 must be finite for predicted matches")
        self.num_pos += int((g >= 0).sum())
        self._tp.append(p[pos] == g[pos])
        self._scores.append(s[pos])
        self.num_pairs += n_pairs

    def compute(self) -> dict[str, object]:
        """Pooled metrics, **all in percent**.

        Returns:
            ``ap`` (VOC all-points AP), ``precision`` and ``recall`` at the full operating point
            (all predictions), ``curve`` = dict of numpy arrays ``recall``, ``precision`` (both in
            percent, one point per ranked match) and ``scores`` (the descending thresholds), plus
            ``num_pos``, ``num_pred``, ``num_tp`` and ``num_pairs``. With no GT positive, ``ap``
            and ``recall`` are NaN; with no prediction, ``precision`` is NaN.
        """
        tp = np.concatenate(self._tp) if self._tp else np.zeros(0, dtype=bool)
        scores = np.concatenate(self._scores) if self._scores else np.zeros(0)
        order = np.argsort(-scores, kind="stable")
        tp, scores = tp[order], scores[order]
        ctp = np.cumsum(tp).astype(np.float64)
        cfp = np.cumsum(~tp).astype(np.float64)
        n = max(self.num_pos, 1)
        recall = ctp / n
        with np.errstate(divide="ignore", invalid="ignore"):
            precision = ctp / np.maximum(ctp + cfp, 1e-9)
        num_tp = int(tp.sum())
        num_pred = int(tp.size)
        nan = float("nan")
        return {
            "ap": 100.0 * _voc_ap(recall, precision) if self.num_pos > 0 else nan,
            "precision": 100.0 * num_tp / num_pred if num_pred > 0 else nan,
            "recall": 100.0 * num_tp / self.num_pos if self.num_pos > 0 else nan,
            "curve": {"recall": 100.0 * recall, "precision": 100.0 * precision, "scores": scores},
            "num_pos": self.num_pos,
            "num_pred": num_pred,
            "num_tp": num_tp,
            "num_pairs": self.num_pairs,
        }


def average_precision(scores, pred_matches, gt_matches) -> float:
    """Pooled AP in percent (§3.2) of one pair (``[N]`` arrays) or of a dataset (sequences of
    per-pair arrays, or ``[B, N]``). See :class:`APAccumulator`."""
    acc = APAccumulator()
    if isinstance(pred_matches, (list, tuple)):
        if not (len(pred_matches) == len(scores) == len(gt_matches)):
            raise ValueError("scores, pred_matches and gt_matches must have the same number of pairs")
        for s, p, g in zip(scores, pred_matches, gt_matches, strict=True):
            acc.add(p, s, g)
    else:
        acc.add(pred_matches, scores, gt_matches)
    return float(acc.compute()["ap"])


def _errors(errors, name: str = "errors") -> np.ndarray:
    e = to_numpy(errors, name)
    if e.dtype == object:
        e = np.array([np.inf if v is None else float(v) for v in e.reshape(-1)])
    if not (np.issubdtype(e.dtype, np.floating) or np.issubdtype(e.dtype, np.integer)):
        raise TypeError(f"{name} must be numeric, got dtype {e.dtype}")
    e = e.reshape(-1).astype(np.float64)
    if e.size == 0:
        raise ValueError(f"{name} is empty")
    e = np.where(np.isnan(e), np.inf, e)  # a NaN error is a failure
    if (e < 0).any():
        raise ValueError(f"{name} must be non-negative")
    return e


def _thresholds(thresholds) -> list[float]:
    ts = [float(t) for t in np.atleast_1d(to_numpy(thresholds, "thresholds")).reshape(-1)]
    if not ts or any(not np.isfinite(t) or t <= 0 for t in ts):
        raise ValueError(f"thresholds must be positive finite numbers, got {thresholds!r}")
    return ts


def error_auc(errors, thresholds: Iterable[float]) -> dict[str, float]:
    """Area under the cumulative error curve up to each threshold, normalised by it (GF
    ``utils/tools.py`` ``cal_error_auc``, §3.1).

    Errors are sorted; recall_k = k/n; the curve starts at (0, 0); for a threshold t it runs up
    to the last error below t and is closed by (t, recall there); AUC = trapezoid area / t,
    **rounded to 4 decimals**. Failures (``inf``, ``None`` or NaN) count as errors above every
    threshold (they are in ``n``).

    Args:
        errors: ``[P]`` per-pair errors (px, degrees, ...), >= 0.
        thresholds: e.g. ``(1, 3, 5)`` px or ``(5, 10, 20)`` degrees.

    Returns:
        ``{"auc@<t>": value in [0, 1] for each t, "mAA": mean of those}``.
    """
    e = np.sort(_errors(errors))
    recall = np.arange(1, e.size + 1, dtype=np.float64) / e.size
    e = np.concatenate(([0.0], e))
    recall = np.concatenate(([0.0], recall))
    out: dict[str, float] = {}
    for t in _thresholds(thresholds):
        last = int(np.searchsorted(e, t))  # "left": errors equal to t are outside
        r = np.concatenate((recall[:last], [recall[last - 1]]))
        x = np.concatenate((e[:last], [t]))
        area = float(np.sum((x[1:] - x[:-1]) * (r[1:] + r[:-1]) / 2.0))
        out[f"auc@{t:g}"] = round(area / t, 4)
    out["mAA"] = float(np.mean(list(out.values())))
    return out


def homography_auc(
    H_est: Sequence[ArrayLike | None],
    H_gt: Sequence[ArrayLike],
    image_size,
    thresholds: Iterable[float] = (1.0, 3.0, 5.0),
) -> dict[str, object]:
    """Corner-error AUC of estimated homographies (§3.1).

    Args:
        H_est: per pair a ``[3, 3]`` estimate (image 0 -> 1) or ``None`` (failure, error = inf);
            a ``[P, 3, 3]`` array/tensor also works (non-finite rows = failures).
        H_gt: ``[P, 3, 3]`` or a sequence of ``[3, 3]``.
        image_size: ``(W, H)`` of image 0 for every pair, or a ``[P, 2]`` sequence.
        thresholds: px (default 1, 3, 5).

    Returns:
        :func:`error_auc`'s dict plus ``errors`` (numpy ``[P]``) and ``median_error``.
    """
    est = list(H_est) if not isinstance(H_est, (np.ndarray, torch.Tensor)) else list(to_numpy(H_est, "H_est"))
    gts = list(H_gt) if not isinstance(H_gt, (np.ndarray, torch.Tensor)) else list(to_numpy(H_gt, "H_gt"))
    if len(est) != len(gts):
        raise ValueError(f"H_est has {len(est)} pairs, H_gt {len(gts)}")
    if len(est) == 0:
        raise ValueError("no pairs")
    sizes = to_numpy(image_size, "image_size")
    if sizes.ndim == 1:
        sizes = np.broadcast_to(sizes, (len(est), 2))
    if sizes.shape != (len(est), 2):
        raise ValueError(f"image_size must be (W, H) or [P, 2], got shape {list(sizes.shape)}")
    errs = []
    for h, g, s in zip(est, gts, sizes, strict=True):
        if h is not None:
            h = to_numpy(h, "H_est").astype(np.float64)
            if not np.isfinite(h).all():
                h = None
        errs.append(corner_error(h, to_numpy(g, "H_gt").astype(np.float64), tuple(float(v) for v in s)))
    errors = np.asarray(errs, dtype=np.float64)
    out: dict[str, object] = dict(error_auc(errors, thresholds))
    out["errors"] = errors
    out["median_error"] = float(np.median(errors))
    return out


def pose_error(R, t, R_gt, t_gt) -> float | np.ndarray:
    """Relative pose error in degrees: ``max(t_err, R_err)`` (§3.3), with the errors of
    :func:`lightgluestick.geometry.pose.relative_pose_error` (translation angle folded to
    ``min(e, 180 - e)``). ``R`` may be ``None`` (failure) → ``inf``."""
    if R is None or t is None:
        return float("inf")
    t_err, r_err = relative_pose_error(R, t, R_gt, t_gt)
    e = np.maximum(t_err, r_err)
    return float(e) if np.ndim(e) == 0 else e


def pose_auc(errors, thresholds: Iterable[float] = (5.0, 10.0, 20.0)) -> dict[str, float]:
    """Pose AUC (degrees, default 5/10/20; the paper's ScanNet plane table uses 10/20/30):
    :func:`error_auc` on per-pair :func:`pose_error` values."""
    return error_auc(errors, thresholds)
