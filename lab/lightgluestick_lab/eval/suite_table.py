"""The suite's counts and tables (layer 5): match counts, collapsed pairs, the per-dataset summary of the
per-pair rows and the markdown table. Used by :mod:`.suite`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .datasets import EvalPair
from .gate import format_gate
from .metrics import APAccumulator
from .protocol import AUC_THRESHOLDS, auc_percent
from .suite_methods import COLLAPSE_MIN_CORRECT, COLLAPSE_RATIO, REFERENCE, MethodSpec


def match_counts(pred: np.ndarray, gt: np.ndarray) -> dict[str, int]:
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
              min_correct: int = COLLAPSE_MIN_CORRECT, ratio: float = COLLAPSE_RATIO) -> list[int]:
    """Indices of the pairs where the reference has ``>= min_correct`` correct matches and the
    method fewer than ``ratio`` times as many (``method < ratio * reference``)."""
    r, m = np.asarray(reference_correct, np.float64), np.asarray(method_correct, np.float64)
    if r.shape != m.shape:
        raise ValueError(f"reference ({r.shape}) and method ({m.shape}) counts differ in length")
    return [int(i) for i in np.flatnonzero((r >= min_correct) & (m < ratio * r))]


def _sum_counts(rows: Sequence[dict[str, int]]) -> dict[str, Any]:
    out = {k: int(sum(r[k] for r in rows)) for k in ("returned", "judged", "correct", "positives")}
    out["precision"] = precision(out["correct"], out["judged"])
    out["pairs"] = len(rows)
    return out


# ----------------------------------------------------------------------------- methods

def _ap(pool: APAccumulator) -> float | None:
    return float(pool.compute()["ap"]) if pool.num_pos else None


def dataset_summary(pairs: Sequence[EvalPair], per_pair: list[dict[str, Any]],
                     pools: dict[str, dict[str, APAccumulator]], specs: Sequence[MethodSpec]) -> dict[str, Any]:
    with_points = [r for r in per_pair if "points" in r["methods"].get(REFERENCE, {})]
    ref = [r["methods"][REFERENCE]["keypoints"]["correct"] for r in with_points]
    out: dict[str, Any] = {"num_pairs": len(pairs), "num_pairs_with_homography": len(with_points),
                           "extract_ms_mean": float(np.mean([r.get("stage_ms", {}).get("extract", np.nan) for r in per_pair])),
                           "methods": {}, "per_pair": per_pair}
    for s in specs:
        times = [r["methods"][s.label]["ms"] for r in per_pair]
        m: dict[str, Any] = {"ms_mean": float(np.mean(times)), "ms_median": float(np.median(times))}
        layers = [r["methods"][s.label]["layers"] for r in per_pair if "layers" in r["methods"][s.label]]
        if layers:
            m["layers_mean"] = float(np.mean(layers))
            kept = [r["methods"][s.label]["node_layers"] for r in per_pair if "node_layers" in r["methods"][s.label]]
            m["node_layers_mean"] = float(np.mean(kept)) if kept else None
        for kind in ("points", "keypoints", "lines"):
            rows = [r["methods"][s.label][kind] for r in per_pair if kind in r["methods"][s.label]]
            if rows:
                m[kind] = {**_sum_counts(rows), "ap": _ap(pools[s.label][kind])}
        errs: dict[str, list[float]] = {}
        for r in per_pair:
            for kind, e in r["methods"][s.label].get("corner_error", {}).items():
                errs.setdefault(kind, []).append(e)
        if errs:  # corner-error AUC (%) at AUC_THRESHOLDS px, failures count as infinite errors
            m["auc"] = {kind: auc_percent(v, AUC_THRESHOLDS) for kind, v in errs.items()}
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
def _f(v: float | None, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def _counts_cell(c: dict[str, Any] | None) -> str:
    return f"{c['returned']} / {c['correct']} / {_f(c['precision'])}" if c else "–"


def _auc_cell(v: Sequence[float] | None) -> str:
    return " / ".join(_f(x) for x in v) if v else "–"


def _auc5(m: dict[str, Any], kind: str) -> str:
    v = m.get("auc", {}).get(kind)
    return _f(v[-1]) if v else "–"


TABLE_HEAD = ("dataset", "method", "pairs", "point AP / kp AP", "kp returned / correct / P",
              "all-node returned / correct / P", "collapsed", "line AP", "line returned / correct / P",
              "H AUC@1/3/5 both", "H AUC@5 pts / lines", "matcher ms")


def format_suite(results: dict[str, Any]) -> str:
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
                     _f(lns["ap"]) if lns else "–", _counts_cell(lns), _auc_cell(m.get("auc", {}).get("points+lines")),
                     f"{_auc5(m, 'points')} / {_auc5(m, 'lines')}", _f(m["ms_mean"])]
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
        "AP: pooled VOC AP (%). H AUC: area under the mean-corner-error curve (%) up to 1 / 3 / 5 px of the "
        "homography the hybrid RANSAC finds from the method's point matches (pts), line matches and both "
        "(failures count as infinite errors). matcher ms: mean per pair of the matching call alone."
    )
    own = [f"{lab} at {info['merge_radius']:g} px" for lab, info in (st.get("methods") or {}).items()
           if info.get("merge_radius") is not None and info["merge_radius"] != st["merge_radius"]]
    if own:
        legend += (" Wireframes at the merge radius the weights were trained with (as Pipeline(weights=W) builds "
                   "them; its own keypoints, junctions and GT): " + ", ".join(own) + ".")
    table = "\n".join(lines) + "\n\n" + legend + "\n"
    gate_md = format_gate(results)
    return table + ("\n" + gate_md if gate_md else "")


