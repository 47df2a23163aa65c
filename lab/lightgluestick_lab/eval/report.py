"""Tables and files of the evaluations: markdown tables, ``results.json``, precision-recall plots."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import APAccumulator
from .protocol import AUC_THRESHOLDS, POSE_THRESHOLDS, RANSAC_KINDS


def _fmt(v: float | None, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}f}"


def format_markdown(results: dict[str, Any]) -> str:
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


def save_results(results: dict[str, Any], pools: dict[str, dict[str, APAccumulator]] | None, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1, default=json_default))
    (out / "table.md").write_text(results["markdown"])
    if not pools:
        return
    from matplotlib.figure import Figure  # no pyplot: the caller's backend stays as it is

    for kind in ("points", "lines"):
        curves = {}
        for m, p in pools.items():
            if p[kind].num_pos:
                c = p[kind].compute()["curve"]
                if len(c["recall"]):
                    curves[m] = (c["precision"] / 100.0, c["recall"] / 100.0)
        if not curves:
            continue
        fig = Figure(figsize=(5, 4))
        ax = fig.add_subplot()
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



__all__ = ["format_markdown", "json_default", "save_results"]
