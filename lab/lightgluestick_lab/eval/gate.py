"""The shipping gate of the suite (layer 5): which ``ours`` column may become the default matcher, and which
may ship as an opt-in model.

:func:`gate` judges one column of a suite result per dataset against :data:`GATE`, :func:`opt_in` against
the opt-in rule :data:`OPT_IN`, :func:`format_gate` writes the tables.
"""

from __future__ import annotations

import math
from typing import Any

from .suite_methods import REFERENCE

#: a default matcher must, on every suite dataset, return >= 0.97x LightGlue-ALIKED's correct point matches
#: at a point precision at most 1 point lower, >= 1.2x LG+Endpoints' correct line matches at a line precision
#: at most 2 points lower, no collapsed pair, and lose at most 1 point of homography AUC@5 (points + lines,
#: the hybrid RANSAC) against the matcher it would replace (the ``ours`` column: the shipped default)
GATE = {"point_ratio": 0.97, "point_precision_drop": 1.0, "line_ratio": 1.2, "line_precision_drop": 2.0,
        "auc5_drop": 1.0}
GATE_LINE_REFERENCE = "lg-endpoints"
#: the column the AUC guard compares with: the shipped default matcher
GATE_AUC_REFERENCE = "ours"
#: the RANSAC kind and the AUC threshold index (5 px) of the guard
GATE_AUC_KIND = "points+lines"
#: a candidate that fails :data:`GATE` may still ship as an opt-in named model (not the default) when, on
#: every suite dataset, its line AP is at least LG+Endpoints' + 3, its line precision at least
#: LG+Endpoints', its kp+j correct point matches at least 0.95x LightGlue-ALIKED's and no pair collapses
OPT_IN = {"line_ap_gain": 3.0, "line_precision_drop": 0.0, "point_ratio": 0.95}

#: the two ways junction targets are counted: "keypoints" (kp, a keypoint matched to a junction is
#: wrong) and "keypoints_j" (kp+j, :func:`lightgluestick_lab.eval.homography.keypoint_rows_junction_gt`)
GATE_POINT_COUNTS = ("keypoints", "keypoints_j")


def _ratio_delta(mine: dict[str, Any] | None, ref: dict[str, Any] | None) -> tuple[float | None, float | None]:
    if not mine or not ref or not ref.get("correct"):
        return None, None
    dp = mine["precision"] - ref["precision"]
    return mine["correct"] / ref["correct"], (float(dp) if math.isfinite(dp) else None)


def gate(results: dict[str, Any], method: str, points: str = "keypoints",
         line_reference: str = GATE_LINE_REFERENCE) -> dict[str, dict[str, Any]]:
    """The shipping gate (:data:`GATE`) of ``method`` on every dataset of a suite result.

    Args:
        results: :func:`run_suite`'s result (or its ``suite.json``).
        method: the label of the column to judge.
        points: the point counts compared with LightGlue-ALIKED's keypoint counts, one of
            :data:`GATE_POINT_COUNTS` (LightGlue returns no junction, so its two counts are equal).
        line_reference: the line reference column (LG+Endpoints).

    Returns:
        ``{dataset: {"point_ratio", "point_precision_delta", "line_ratio", "line_precision_delta",
        "collapsed", "auc5_delta", "checks": {name: bool}, "passed": bool}}``; a check whose reference or
        counts are missing on a dataset (no homography, no line GT) is left out, a missing reference column
        raises ``ValueError``. The AUC guard (``auc5_delta``: AUC@5 of :data:`GATE_AUC_KIND` minus that of
        :data:`GATE_AUC_REFERENCE`) runs when that column is in the result and is not ``method`` itself.
    """
    if points not in GATE_POINT_COUNTS:
        raise ValueError(f"points must be one of {GATE_POINT_COUNTS}, got {points!r}")
    out: dict[str, dict[str, Any]] = {}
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
        checks: dict[str, bool] = {}
        if pr is not None:
            checks["points"] = pr >= GATE["point_ratio"]
            checks["point_precision"] = pd is not None and pd >= -GATE["point_precision_drop"]
        if lr is not None:
            checks["lines"] = lr >= GATE["line_ratio"]
            checks["line_precision"] = ld is not None and ld >= -GATE["line_precision_drop"]
        if "collapsed" in m:
            checks["collapsed"] = m["collapsed"] == 0
        ad = None
        ref_auc = ms.get(GATE_AUC_REFERENCE, {}).get("auc", {}).get(GATE_AUC_KIND)
        my_auc = m.get("auc", {}).get(GATE_AUC_KIND)
        if method != GATE_AUC_REFERENCE and ref_auc and my_auc:
            ad = float(my_auc[-1] - ref_auc[-1])
            checks["auc5"] = ad >= -GATE["auc5_drop"]
        out[name] = {"point_ratio": pr, "point_precision_delta": pd, "line_ratio": lr, "line_precision_delta": ld,
                     "collapsed": m.get("collapsed"), "auc5_delta": ad, "checks": checks,
                     "passed": bool(checks) and all(checks.values())}
    return out


def opt_in(results: dict[str, Any], method: str, line_reference: str = GATE_LINE_REFERENCE) -> dict[str, dict[str, Any]]:
    """The opt-in rule (:data:`OPT_IN`) of ``method`` on every dataset of a suite result.

    Returns:
        ``{dataset: {"line_ap_gain", "line_precision_delta", "point_ratio", "collapsed", "checks", "passed"}}``;
        points are counted kp+j (the matches users get) against LightGlue-ALIKED's keypoint matches; a check
        without its counts on a dataset is left out, as in :func:`gate`.
    """
    g = gate(results, method, "keypoints_j", line_reference)
    out: dict[str, dict[str, Any]] = {}
    for name, d in results["datasets"].items():
        ms = d["methods"]
        mine, ref = ms[method].get("lines") or {}, ms[line_reference].get("lines") or {}
        gain = None
        if mine.get("ap") is not None and ref.get("ap") is not None:
            gain = float(mine["ap"] - ref["ap"])
        r = g[name]
        checks: dict[str, bool] = {}
        if gain is not None:
            checks["line_ap"] = gain >= OPT_IN["line_ap_gain"]
        if r["line_ratio"] is not None:
            checks["line_precision"] = (r["line_precision_delta"] is not None
                                        and r["line_precision_delta"] >= -OPT_IN["line_precision_drop"])
        if r["point_ratio"] is not None:
            checks["points"] = r["point_ratio"] >= OPT_IN["point_ratio"]
        if r["collapsed"] is not None:
            checks["collapsed"] = r["collapsed"] == 0
        out[name] = {"line_ap_gain": gain, "line_precision_delta": r["line_precision_delta"],
                     "point_ratio": r["point_ratio"], "collapsed": r["collapsed"], "checks": checks,
                     "passed": bool(checks) and all(checks.values())}
    return out


#: fewest correct point matches that fix a homography (its minimal sample): on a pair where no trunk column
#: (:data:`TRUNK_COLUMNS`) reaches it, the point matcher has no geometry to carry lines by
MIN_SAMPLE_POINTS = 4
#: the columns that run the frozen point matcher unchanged: LightGlue-ALIKED, LG+Endpoints, the shipped default
TRUNK_COLUMNS = (REFERENCE, GATE_LINE_REFERENCE, GATE_AUC_REFERENCE)


def line_reach(results: dict[str, Any], line_reference: str = GATE_LINE_REFERENCE) -> dict[str, dict[str, Any]]:
    """What any matcher built on the same point matcher can reach on lines, per dataset of a suite result.

    The point matcher is judged by the columns that run it unchanged, :data:`TRUNK_COLUMNS` (LightGlue, LG+E,
    the shipped default), never by a candidate's own column, so a candidate cannot move its own bound. A pair
    is *beyond every matcher* when it has point ground truth and none of those columns returns one correct
    point match on it, and *below a homography* when none returns :data:`MIN_SAMPLE_POINTS` (those include
    the pairs beyond). A model that keeps the point matcher's layers (a trained line path on a frozen trunk)
    matches lines through the same node states, so its correct line matches on the other pairs are at most
    their GT lines: ``ceiling`` (those GT lines over the line reference's correct matches) bounds its line
    ratio, and ``ap_bound`` (those GT lines over all GT lines, in %) its pooled line AP, as long as it matches
    no line on the pairs beyond every matcher; ``ceiling_h`` and ``ap_bound_h`` are the same bounds with the
    pairs below a homography left out. A candidate above a bound matches lines where the trunk has no points.

    Returns:
        ``{dataset: {"pairs", "beyond", "below_h", "positives", "reachable", "reachable_h",
        "reference_correct", "reference_ap", "ceiling", "ap_bound", "ceiling_h", "ap_bound_h"}}`` for the
        datasets with per-pair line counts of ``line_reference``.
    """
    # each bound leaves out the pairs where the trunk's best column has fewer correct points than the tier's
    tiers = {"": 1, "_h": MIN_SAMPLE_POINTS}
    out: dict[str, dict[str, Any]] = {}
    for name, d in results["datasets"].items():
        rows = d.get("per_pair") or []
        ref = d["methods"].get(line_reference, {}).get("lines")
        if not rows or not ref:
            continue
        left_out, reach, pos = dict.fromkeys(tiers, 0), dict.fromkeys(tiers, 0), 0
        for row in rows:
            ms = row["methods"]
            lines = ms.get(line_reference, {}).get("lines")
            if lines is None:
                continue
            counts = [ms[c]["points"]["correct"] for c in (*TRUNK_COLUMNS, line_reference)
                      if ms.get(c, {}).get("points") is not None]
            best = max(counts) if counts else None
            pos += lines["positives"]
            for tier, need in tiers.items():
                if best is not None and best < need:
                    left_out[tier] += 1
                else:
                    reach[tier] += lines["positives"]
        c = ref["correct"]
        r: dict[str, Any] = {"pairs": len(rows), "beyond": left_out[""], "below_h": left_out["_h"], "positives": pos,
                             "reference_correct": c, "reference_ap": ref.get("ap")}
        for tier in tiers:
            r[f"reachable{tier}"] = reach[tier]
            r[f"ceiling{tier}"] = reach[tier] / c if c else None
            r[f"ap_bound{tier}"] = 100.0 * reach[tier] / pos if pos else None
        out[name] = r
    return out


def gate_verdicts(results: dict[str, Any]) -> dict[str, Any]:
    """The gate of every ``ours`` column of a suite result, under both point counts, and its opt-in rule:
    ``{label: {"keypoints": gate(...), "keypoints_j": gate(...), "opt_in": opt_in(...), "passed":
    {"keypoints": bool, "keypoints_j": bool, "opt_in": bool}}}`` (what ``gate.json`` holds; ``{}`` when the
    reference columns did not run)."""
    cols = [lbl for lbl, info in results.get("settings", {}).get("methods", {}).items() if info.get("kind") == "ours"]
    first = next(iter(results["datasets"].values()), {"methods": {}})["methods"]
    if not cols or REFERENCE not in first or GATE_LINE_REFERENCE not in first:
        return {}
    out: dict[str, Any] = {}
    for label in cols:
        per = {pts: gate(results, label, pts) for pts in GATE_POINT_COUNTS}
        try:
            per["opt_in"] = opt_in(results, label)
        except ValueError:  # an older result without kp+j counts
            pass
        out[label] = {**per, "passed": {pts: all(r["passed"] for r in v.values()) for pts, v in per.items()}}
    return out


#: decimals added at most so that a failing value does not print as its bound (then it is cut toward -inf)
_EXTRA_DIGITS = 3


def _mark(v: float | None, ok: bool | None, fmt: str, bound: float | None = None) -> str:
    """``v`` as ``fmt`` (``".2f"``, ``"+.1f"``) with its verdict. Every check reads ``v >= bound``; a failing
    value that would round onto its bound (+2.998 against +3 as "+3.0") gets more decimals, so that the
    printed number fails the rule as the value does."""
    if v is None:
        return "–"
    text = format(v, fmt)
    if ok is False and bound is not None and v < bound:
        sign, digits = ("+" if fmt.startswith("+") else ""), int(fmt.rstrip("f").split(".")[1])
        for d in range(digits, digits + _EXTRA_DIGITS + 1):
            text = format(v, f"{sign}.{d}f")
            if float(text) < bound:
                break
        else:  # still rounds onto the bound: cut toward -inf at the last digit
            text = format(math.floor(v * 10 ** d) / 10 ** d, f"{sign}.{d}f")
    return text + ("" if ok is None else (" ✔" if ok else " ✘"))


def format_gate(results: dict[str, Any]) -> str:
    """Markdown gate tables of every ``ours`` column (empty when the reference columns are missing)."""
    cols = [lbl for lbl, info in results.get("settings", {}).get("methods", {}).items() if info.get("kind") == "ours"]
    first = next(iter(results["datasets"].values()), {"methods": {}})["methods"]
    if not cols or REFERENCE not in first or GATE_LINE_REFERENCE not in first:
        return ""
    g = GATE
    head = ("method", "dataset", "kp correct vs LG", "kp P − LG", "kp+j correct vs LG", "kp+j P − LG",
            "lines correct vs LG+E", "line P − LG+E", "collapsed", f"AUC@5 both − {GATE_AUC_REFERENCE}",
            "passes (kp / kp+j)")
    out = [f"Gate: points >= {g['point_ratio']:g}x LightGlue's correct keypoint matches at precision >= "
           f"−{g['point_precision_drop']:g}; lines >= {g['line_ratio']:g}x LG+Endpoints' correct matches at "
           f"precision >= −{g['line_precision_drop']:g}; no collapsed pair; homography AUC@5 (points + lines) >= "
           f"−{g['auc5_drop']:g} against the shipped default ({GATE_AUC_REFERENCE}"
           f"{'' if GATE_AUC_REFERENCE in first else ': not in this run, so not checked'}). kp: a keypoint "
           "matched to a junction is wrong; kp+j: a keypoint matched to a junction is judged by the all-node GT.", "",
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
                     _mark(a["point_ratio"], ca.get("points"), ".2f", g["point_ratio"]),
                     _mark(a["point_precision_delta"], ca.get("point_precision"), "+.1f", -g["point_precision_drop"]),
                     _mark(b["point_ratio"], cb.get("points"), ".2f", g["point_ratio"]),
                     _mark(b["point_precision_delta"], cb.get("point_precision"), "+.1f", -g["point_precision_drop"]),
                     _mark(a["line_ratio"], ca.get("lines"), ".2f", g["line_ratio"]),
                     _mark(a["line_precision_delta"], ca.get("line_precision"), "+.1f", -g["line_precision_drop"]),
                     "–" if a["collapsed"] is None else str(a["collapsed"]),
                     _mark(a["auc5_delta"], ca.get("auc5"), "+.1f", -g["auc5_drop"]),
                     f"{'yes' if a['passed'] else 'no'} / {'yes' if b['passed'] else 'no'}"]
            out.append("| " + " | ".join(cells) + " |")
        verdict = [all(r["passed"] for r in x.values()) for x in (strict, loose)]
        out.append(f"| **{label}** | **every dataset** | | | | | | | | | **{'yes' if verdict[0] else 'no'} / "
                   f"{'yes' if verdict[1] else 'no'}** |")
    opt = []
    for label in cols:
        try:
            rows = opt_in(results, label)
        except ValueError:  # an older result without kp+j counts
            continue
        for name, r in rows.items():
            c = r["checks"]
            opt.append("| " + " | ".join([
                label, name, _mark(r["line_ap_gain"], c.get("line_ap"), "+.1f", OPT_IN["line_ap_gain"]),
                _mark(r["line_precision_delta"], c.get("line_precision"), "+.1f", -OPT_IN["line_precision_drop"]),
                _mark(r["point_ratio"], c.get("points"), ".2f", OPT_IN["point_ratio"]),
                "–" if r["collapsed"] is None else str(r["collapsed"]), "yes" if r["passed"] else "no"]) + " |")
        opt.append(f"| **{label}** | **every dataset** | | | | | **{'yes' if all(r['passed'] for r in rows.values()) else 'no'}** |")
    if opt:
        o = OPT_IN
        drop = f" − {o['line_precision_drop']:g}" if o["line_precision_drop"] else ""
        out += ["", f"Opt-in rule (a named model that is not the default): line AP >= LG+Endpoints' + "
                    f"{o['line_ap_gain']:g}, line precision >= LG+Endpoints'{drop}, kp+j "
                    f"correct points >= {o['point_ratio']:g}x LightGlue's, no collapsed pair, on every dataset.", "",
                "| method | dataset | line AP − LG+E | line P − LG+E | kp+j correct vs LG | collapsed | qualifies |",
                "|---|---|---|---|---|---|---|", *opt]
    out += format_line_reach(results)
    return "\n".join(out) + "\n"


def format_line_reach(results: dict[str, Any]) -> list[str]:
    """The markdown lines of the line-reach table (:func:`line_reach`), a blank line first; ``[]`` when no
    dataset has per-pair line counts of the line reference. Each bound is given twice: over the pairs with at
    least one correct point match in a trunk column, and over those with :data:`MIN_SAMPLE_POINTS`."""
    reach = line_reach(results)
    if not reach:
        return []
    n, need = MIN_SAMPLE_POINTS, OPT_IN["line_ap_gain"]
    out = ["", "Line reach on a frozen point matcher: the pairs where no column that runs it unchanged "
               f"(LightGlue, LG+E, the default) returns one correct point match (beyond every matcher) or {n} "
               "(below a homography), and the GT lines of the other pairs, which bound the correct line matches "
               "and the line AP of a model on the same trunk that matches no line where the point matcher finds "
               f"nothing (`gate.line_reach`; each bound over the pairs with >= 1 / >= {n} correct points).", "",
           f"| dataset | pairs | beyond every matcher / below a homography | GT lines on the others (>= 1 / >= {n}) "
           f"/ all | LG+E correct lines | {GATE['line_ratio']:g}x LG+E | ceiling vs LG+E | line AP bound | "
           f"LG+E line AP + {need:g} |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in reach.items():
        need_ap = "–" if r["reference_ap"] is None else f"{r['reference_ap'] + need:.1f}"
        out.append(f"| {name} | {r['pairs']} | {r['beyond']} / {r['below_h']} | {r['reachable']} / "
                   f"{r['reachable_h']} / {r['positives']} | {r['reference_correct']} | "
                   f"{GATE['line_ratio'] * r['reference_correct']:.0f} | "
                   f"{_mark(r['ceiling'], None, '.2f')} / {_mark(r['ceiling_h'], None, '.2f')} | "
                   f"{_mark(r['ap_bound'], None, '.1f')} / {_mark(r['ap_bound_h'], None, '.1f')} | {need_ap} |")
    return out
