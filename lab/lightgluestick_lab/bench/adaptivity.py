"""``python -m lightgluestick_lab.bench adaptivity``: accuracy against speed of early exit and point pruning.

Runs the no-regression suite (:func:`lightgluestick_lab.eval.suite.run_suite`: every image extracted once,
every configuration matching the same wireframes, interleaved pair by pair so that load from other
processes hits all of them alike) for the grid ``depth_confidence`` x ``width_confidence`` (default
``{off, 0.9, 0.95, 0.98} x {off, 0.95, 0.99}``, ``-1`` = off) with the default weights, and prints per
dataset and configuration (``--weights``: another matcher file or registry name, e.g. a trained
variant, whose exit and pruning classifiers were refitted on junction graphs): point AP (all nodes), keypoint AP, line AP, keypoint and line precision,
the layers run, the share of node x layer updates kept by pruning, the matcher's mean ms and its ratio
to "off / off".

**Choice rule** (the fast-by-default issue): among the configurations whose point AP, keypoint AP and
line AP are each within ``--ap-tolerance`` (0.5) of "off / off" on *every* dataset, the one with the
lowest total matcher time; ties within 2 % go to the one running fewer node x layer updates (that
count does not depend on the machine's load). ``--plot FILE`` draws AP against relative matcher time
(the paper's Fig. 1 trade-off), one panel per AP kind.

Timing: ``--threads`` torch threads (default 1: on a shared machine, one thread and the interleaving
keep the ratios steady; see :mod:`lightgluestick_lab.bench.matcher`), wall clock of the matching call.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

OFF = -1.0
DEFAULT_DEPTHS = (OFF, 0.9, 0.95, 0.98)
DEFAULT_WIDTHS = (OFF, 0.95, 0.99)
AP_KINDS = (("points", "point AP"), ("keypoints", "kp AP"), ("lines", "line AP"))


def config_label(depth: float, width: float) -> str:
    """The suite method of one grid cell: ``ours(depth=D;width=W)`` (``-1`` = off)."""
    return f"ours(depth={depth:g};width={width:g})"


def _fmt(v: float) -> str:
    return "off" if v == OFF else f"{v:g}"


def parse_grid(text: str, name: str) -> tuple[float, ...]:
    """``"off,0.9,0.95"`` -> ``(-1.0, 0.9, 0.95)``; each value ``off`` / ``-1`` or in (0, 1]."""
    vals: list[float] = []
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        if item.lower() == "off":
            vals.append(OFF)
            continue
        try:
            v = float(item)
        except ValueError:
            raise ValueError(f"{name}: {item!r} is not a number or 'off'") from None
        if not (v == OFF or 0 < v <= 1):
            raise ValueError(f"{name}: {v} must be off (-1) or in (0, 1]")
        vals.append(v)
    if not vals:
        raise ValueError(f"{name}: no values")
    if len(set(vals)) != len(vals):
        raise ValueError(f"{name}: duplicate values in {text!r}")
    return tuple(vals)


def summarise(results: dict[str, Any], grid: Sequence[tuple[float, float]], ap_tolerance: float = 0.5
              ) -> dict[str, Any]:
    """Per configuration: per-dataset APs, precisions, layers, node-layer share, ms; which pass the
    AP rule against ``(off, off)`` (which must be in ``grid``), and the chosen one.

    Returns ``{"rows": [...], "passing": [labels], "chosen": {"depth_confidence", "width_confidence", ...}}``.
    """
    if (OFF, OFF) not in grid:
        raise ValueError("the grid must contain (off, off), the reference of the AP rule")
    ref = config_label(OFF, OFF)
    rows: list[dict[str, Any]] = []
    datasets = results["datasets"]
    for d, w in grid:
        label = config_label(d, w)
        row: dict[str, Any] = {"label": label, "depth_confidence": d, "width_confidence": w, "datasets": {},
                               "passes": True, "worst_ap_drop": 0.0}
        total_ms = total_ref = 0.0
        work = []
        for name, ds in datasets.items():
            m, r = ds["methods"][label], ds["methods"][ref]
            n = ds["num_pairs"]
            cell: dict[str, Any] = {"ms": m["ms_mean"], "ms_ratio": m["ms_mean"] / r["ms_mean"],
                                    "layers": m.get("layers_mean"), "node_layers": m.get("node_layers_mean")}
            for kind, _ in AP_KINDS:
                a, b = (m.get(kind) or {}).get("ap"), (r.get(kind) or {}).get("ap")
                cell[kind] = a
                cell[f"{kind}_precision"] = (m.get(kind) or {}).get("precision")
                if a is not None and b is not None:
                    drop = b - a
                    row["worst_ap_drop"] = max(row["worst_ap_drop"], drop)
                    if drop > ap_tolerance:
                        row["passes"] = False
            total_ms += m["ms_mean"] * n
            total_ref += r["ms_mean"] * n
            if cell["layers"] is not None:
                work.append((cell["layers"] * (cell["node_layers"] or 1.0), n))
            row["datasets"][name] = cell
        row["ms_ratio"] = total_ms / total_ref if total_ref > 0 else float("nan")
        # node x layer updates per pair, pooled over the datasets (machine-independent work count)
        row["work"] = sum(a * n for a, n in work) / max(sum(n for _, n in work), 1) if work else None
        rows.append(row)
    passing = [r for r in rows if r["passes"]]
    best = min(r["ms_ratio"] for r in passing)
    near = [r for r in passing if r["ms_ratio"] <= best * 1.02]
    chosen = min(near, key=lambda r: (r["work"] if r["work"] is not None else float("inf"), r["ms_ratio"]))
    return {"rows": rows, "passing": [r["label"] for r in passing], "chosen": chosen, "ap_tolerance": ap_tolerance}


def format_table(summary: dict[str, Any]) -> str:
    """Markdown: one row per dataset x configuration, then one row per configuration overall."""
    def f(v: float | None, digits: int = 1) -> str:
        return "–" if v is None else f"{v:.{digits}f}"

    head = ("dataset", "depth", "width", "point AP", "kp AP", "line AP", "kp P", "line P", "layers",
            "node-layers kept", "matcher ms", "ms / off")
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = list(summary["rows"][0]["datasets"]) if summary["rows"] else []
    for name in names:
        for i, r in enumerate(summary["rows"]):
            c = r["datasets"][name]
            out.append("| " + " | ".join([
                name if i == 0 else "", _fmt(r["depth_confidence"]), _fmt(r["width_confidence"]),
                f(c["points"]), f(c["keypoints"]), f(c["lines"]), f(c["keypoints_precision"]),
                f(c["lines_precision"]), f(c["layers"], 2), f(None if c["node_layers"] is None else 100 * c["node_layers"]) + " %",
                f(c["ms"], 0), f(c["ms_ratio"], 2)]) + " |")
    out += ["", f"| depth | width | worst AP drop vs off | passes (<= {summary['ap_tolerance']:g}) "
            "| node x layer work / pair | total ms / off |", "|---|---|---|---|---|---|"]
    for r in summary["rows"]:
        out.append(f"| {_fmt(r['depth_confidence'])} | {_fmt(r['width_confidence'])} | {r['worst_ap_drop']:.2f} | "
                   f"{'yes' if r['passes'] else 'no'} | {f(r['work'], 2)} | {r['ms_ratio']:.2f} |")
    c = summary["chosen"]
    out += ["", f"chosen: depth_confidence = {_fmt(c['depth_confidence'])}, width_confidence = "
            f"{_fmt(c['width_confidence'])} ({c['ms_ratio']:.2f}x the time of off/off, worst AP drop "
            f"{c['worst_ap_drop']:.2f})"]
    return "\n".join(out) + "\n"


def plot(summary: dict[str, Any], path: str) -> None:
    """AP change against relative matcher time, one panel per AP kind, a colour per dataset (the
    paper's Fig. 1 trade-off); the dashed line is the tolerance of the choice rule."""
    import matplotlib
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 3.8), layout="constrained")
    axes = fig.subplots(1, len(AP_KINDS))
    names = list(summary["rows"][0]["datasets"])
    colours = matplotlib.colormaps["tab10"]
    chosen = summary["chosen"]["label"]
    ref = config_label(OFF, OFF)
    for ax, (kind, title) in zip(axes, AP_KINDS, strict=True):
        for j, name in enumerate(names):
            base = next(r["datasets"][name][kind] for r in summary["rows"] if r["label"] == ref)
            if base is None:
                continue
            pts = sorted((r["datasets"][name]["ms_ratio"], r["datasets"][name][kind] - base, r["label"])
                         for r in summary["rows"] if r["datasets"][name][kind] is not None)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o", color=colours(j), label=name, ms=4)
            for x, y, lab in pts:
                if lab == chosen:
                    ax.plot([x], [y], "*", color=colours(j), ms=13, markeredgecolor="k")
                elif lab.endswith("width=-1)") and "depth=-1" not in lab:  # early exit alone: annotate depth
                    ax.annotate(lab[len("ours(depth="):].split(";")[0], (x, y), fontsize=6, xytext=(2, 2),
                                textcoords="offset points")
        ax.axhline(-summary["ap_tolerance"], color="k", ls="--", lw=0.8)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel("matcher time / time without adaptivity")
        ax.set_ylabel(f"{title} change vs off (points of %)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Early exit x point pruning against both off (star: chosen default; dashed: the AP tolerance; "
                 "labels: early exit alone)", fontsize=9)
    fig.savefig(path, dpi=110)


def merge_runs(folders: Sequence[str]) -> dict[str, Any]:
    """The datasets of several runs' ``suite.json`` in one result (runs split over processes); a
    dataset present twice is a ValueError. ``settings`` are the first run's, ``elapsed_s`` summed."""
    merged: dict[str, Any] = {}
    for f in folders:
        r = json.loads((Path(f.strip()) / "suite.json").read_text())
        if not merged:
            merged = {"task": r["task"], "settings": dict(r["settings"]), "datasets": {}}
            merged["settings"]["elapsed_s"] = 0.0
        for name, d in r["datasets"].items():
            if name in merged["datasets"]:
                raise ValueError(f"dataset {name!r} is in more than one run")
            merged["datasets"][name] = d
        merged["settings"]["elapsed_s"] += float(r["settings"].get("elapsed_s") or 0.0)
    if not merged:
        raise ValueError("no runs given")
    return merged


def main(argv: Sequence[str] | None = None) -> int:
    from lightgluestick.options import add_weights

    p = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench adaptivity",
                                description=__doc__.split("\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--depths", default="off,0.9,0.95,0.98", help="depth_confidence values (off = -1)")
    p.add_argument("--widths", default="off,0.95,0.99", help="width_confidence values (off = -1)")
    p.add_argument("--datasets", default=None, help="suite datasets (default: all of the suite)")
    p.add_argument("--max-pairs", type=int, default=None, help="first N pairs of every dataset")
    p.add_argument("--n-pairs", type=int, default=None, help="pairs of each synthetic set (suite default)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--ap-tolerance", type=float, default=0.5)
    p.add_argument("--out", default=None, help="folder for adaptivity.md / adaptivity.json (+ the suite's files)")
    p.add_argument("--plot", default=None, help="PNG of AP against relative time")
    add_weights(p, "matcher weights of every grid cell")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--from-runs", default=None,
                   help="comma-separated --out folders of earlier runs (their suite.json, same grid): summarise "
                        "their datasets together instead of running")
    args = p.parse_args(argv)
    import torch

    from ..eval.suite import DEFAULT_N_PAIRS, SUITE_DATASETS, run_suite

    try:
        depths, widths = parse_grid(args.depths, "--depths"), parse_grid(args.widths, "--widths")
        if OFF not in depths or OFF not in widths:
            raise ValueError("--depths and --widths must contain off (the reference)")
        if args.threads < 1 or (args.max_pairs is not None and args.max_pairs < 1) or args.ap_tolerance < 0:
            raise ValueError("--threads and --max-pairs must be >= 1, --ap-tolerance >= 0")
        if args.weights is not None:
            from lightgluestick.weights import resolve

            try:
                resolve(args.weights)
            except FileNotFoundError as e:
                raise ValueError(f"--weights: {e}") from None
    except ValueError as e:
        print(f"bench adaptivity: error: {e}", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    grid = [(d, w) for d in depths for w in widths]
    methods = [config_label(d, w) for d, w in grid] + ["lightglue"]
    if args.from_runs:
        try:
            res = merge_runs([x for x in args.from_runs.split(",") if x.strip()])
        except (OSError, ValueError, KeyError) as e:
            print(f"bench adaptivity: error: {e}", file=sys.stderr)
            return 2
    else:
        res = run_suite(methods=methods, datasets=args.datasets or SUITE_DATASETS, out=args.out,
                        n_pairs=args.n_pairs or DEFAULT_N_PAIRS, max_pairs=args.max_pairs,
                        pipeline_kwargs=None if args.weights is None else {"weights": args.weights},
                        progress=not args.no_progress)
    summary = summarise(res, grid, args.ap_tolerance)
    text = format_table(summary)
    cap = torch.backends.cpu.get_cpu_capability()
    ours = (res["settings"].get("methods") or {}).get(config_label(OFF, OFF)) or {}
    print(f"# adaptivity: weights {ours.get('name') or ours.get('file') or args.weights or 'default'}, "
          f"{args.threads} torch thread(s), CPU capability {cap}, load average "
          f"{os.getloadavg()[0]:.1f}, suite elapsed {res['settings']['elapsed_s']} s\n")
    print(text)
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "adaptivity.md").write_text(text)
        (Path(args.out) / "adaptivity.json").write_text(json.dumps(summary, indent=1, default=float))
    if args.plot:
        plot(summary, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
