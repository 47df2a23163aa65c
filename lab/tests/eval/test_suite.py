"""eval.suite: counts, precision, collapsed pairs, the table, method parsing, CLI errors, one tiny run."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from lightgluestick_lab.eval import gate as suite_gate
from lightgluestick_lab.eval import homography, protocol, suite, suite_table


# ----------------------------------------------------------------------------- counting
def test_match_counts_hand_case():
    pred = np.array([2, -1, 0, 3, 1])
    gt = np.array([2, 1, -2, 0, -1])
    # returned: rows 0, 2, 3, 4; row 2 has GT -2 (ignored) -> 3 judged; only row 0 is right;
    # positives: rows 0, 1, 3 (row 1 is a positive nobody predicted)
    assert suite.match_counts(pred, gt) == {"returned": 4, "judged": 3, "correct": 1, "positives": 3}
    assert suite.precision(1, 3) == pytest.approx(100 / 3)
    assert math.isnan(suite.precision(0, 0))
    with pytest.raises(ValueError, match="shape"):
        suite.match_counts(pred, gt[:3])


def test_keypoint_counts_count_a_junction_match_as_wrong():
    # image 0: 2 junctions + 3 keypoints, image 1: 1 junction + 3 keypoints (node 1 + k = keypoint k)
    pred_nodes = np.array([0, -1, 3, 0, -1])  # junction rows are not counted; kp0 -> kp2, kp1 -> junction 0
    gt_kp = np.array([2, 1, -1])
    p, g = homography.keypoint_only(pred_nodes, gt_kp, j0=2, j1=1)
    assert suite.match_counts(p, g) == {"returned": 2, "judged": 2, "correct": 1, "positives": 2}
    # the same predictions at node level against all-node GT count the junction row too
    gt_nodes = np.array([0, -1, 3, 2, -1])
    assert suite.match_counts(pred_nodes, gt_nodes) == {"returned": 3, "judged": 3, "correct": 2, "positives": 3}


def test_kp_j_counts_judge_a_junction_target_by_the_all_node_gt():
    # image 0: 1 junction + 4 keypoints; image 1: 2 junctions + 2 keypoints (node 2 + k = keypoint k)
    pred = np.array([-1, 0, 3, 1, -1])       # kp0 -> junction 0, kp1 -> kp1, kp2 -> junction 1, kp3 unmatched
    gt_kp = np.array([-1, 1, -2, 0])         # among keypoints: kp0 has no partner, kp2 is ignored
    gt_all = np.array([1, 0, 3, 1, 2])       # on all nodes: kp0's partner is junction 0, kp2's junction 1
    strict = suite.match_counts(*homography.keypoint_only(pred, gt_kp, j0=1, j1=2))
    assert strict == {"returned": 3, "judged": 2, "correct": 1, "positives": 2}
    p, lab = homography.keypoint_rows_junction_gt(pred, gt_kp, gt_all, j0=1, j1=2)
    assert p.tolist() == [0, 3, 1, -1] and lab.tolist() == [0, 3, 1, 2]
    assert suite.match_counts(p, lab) == {"returned": 3, "judged": 3, "correct": 3, "positives": 4}
    # a junction target that is not the all-node partner stays wrong; an ignored all-node row is not judged
    p, lab = homography.keypoint_rows_junction_gt(np.array([-1, 1, 3, 0, -1]), gt_kp, np.array([1, 0, 3, -2, 2]), 1, 2)
    assert suite.match_counts(p, lab) == {"returned": 3, "judged": 2, "correct": 1, "positives": 3}
    with pytest.raises(ValueError, match="rows"):
        homography.keypoint_rows_junction_gt(pred, gt_kp[:3], gt_all, 1, 2)


def test_kp_j_equals_kp_without_junction_targets():
    rng = np.random.default_rng(0)
    j0, j1, k0, k1 = 5, 4, 40, 30
    for _ in range(20):
        pred = np.where(rng.random(j0 + k0) < 0.6, rng.integers(j1, j1 + k1, j0 + k0), -1)  # keypoint targets only
        gt_kp = rng.integers(-2, k1, k0)
        gt_all = rng.integers(-2, j1 + k1, j0 + k0)
        a = suite.match_counts(*homography.keypoint_only(pred, gt_kp, j0, j1))
        b = suite.match_counts(*homography.keypoint_rows_junction_gt(pred, gt_kp, gt_all, j0, j1))
        assert a == b


def _gate_results(kp_ours, kp_j_ours, kp_lg, lines_ours, lines_lge, collapsed=0):
    """One dataset's columns; every count is given as (correct matches, precision %)."""
    def c(correct, prec):
        judged = round(100 * correct / prec)
        return {"returned": judged, "judged": judged, "correct": correct, "positives": correct,
                "precision": float(prec), "pairs": 1}
    return {"ours@x": {"keypoints": c(*kp_ours), "keypoints_j": c(*kp_j_ours), "lines": c(*lines_ours),
                       "collapsed": collapsed},
            "lightglue": {"keypoints": c(*kp_lg), "keypoints_j": c(*kp_lg)},
            "lg-endpoints": {"keypoints": c(*kp_lg), "lines": c(*lines_lge), "collapsed": 0}}


def test_gate_hand_cases():
    # d1 passes at the bounds: 97 vs 100 correct keypoint matches (0.97x) at 96.0 vs 97.0 % (-1.0); lines
    # 120 vs 100 (1.2x) at 78 vs 80 % (-2.0). d2: the strict count is short (0.90x at -7), kp+j passes,
    # line precision -2.5, one collapsed pair.
    res = {"settings": {"methods": {"ours@x": {"kind": "ours"}, "lightglue": {"kind": "lightglue"},
                                    "lg-endpoints": {"kind": "lg-endpoints"}}},
           "datasets": {"d1": {"methods": _gate_results((97, 96.0), (97, 96.0), (100, 97.0), (120, 78.0), (100, 80.0))},
                        "d2": {"methods": _gate_results((90, 90.0), (99, 97.0), (100, 97.0), (130, 77.5), (100, 80.0),
                                                        collapsed=1)}}}
    g = suite.gate(res, "ours@x")
    assert g["d1"]["passed"] and g["d1"]["point_ratio"] == pytest.approx(0.97)
    assert g["d1"]["line_ratio"] == pytest.approx(1.2) and g["d1"]["line_precision_delta"] == pytest.approx(-2.0)
    assert not g["d2"]["passed"] and g["d2"]["checks"] == {"points": False, "point_precision": False, "lines": True,
                                                          "line_precision": False, "collapsed": False}
    gj = suite.gate(res, "ours@x", points="keypoints_j")
    assert gj["d2"]["checks"]["points"] and gj["d2"]["checks"]["point_precision"] and not gj["d2"]["passed"]
    md = suite.format_gate(res)
    assert "| ours@x | d2 | 0.90 ✘ | -7.0 ✘ | 0.99 ✔ | +0.0 ✔ |" in md and "**no / no**" in md
    res["datasets"]["d1"]["methods"]["lightglue"]["keypoints"]["precision"] = 97.01  # just over 1 point lower
    assert not suite.gate(res, "ours@x")["d1"]["checks"]["point_precision"]
    with pytest.raises(ValueError, match="no column"):
        suite.gate(res, "ours@y")
    with pytest.raises(ValueError, match="points must be"):
        suite.gate(res, "ours@x", points="all")
    del res["datasets"]["d1"]["methods"]["ours@x"]["keypoints_j"]
    with pytest.raises(ValueError, match="older version"):
        suite.gate(res, "ours@x", points="keypoints_j")
    assert "| – | – |" in suite.format_gate(res)  # the older result: kp+j cells left empty


def test_gate_auc_guard_against_the_shipped_default():
    # AUC@5 (points + lines) of the candidate minus the default's: -1.0 passes, -1.1 fails; the default's own
    # column is not judged against itself; without an ``ours`` column the guard is not run (and the table says so)
    def res_with(auc_mine, auc_default, with_default=True):
        ms = _gate_results((100, 97.0), (100, 97.0), (100, 97.0), (130, 80.0), (100, 80.0))
        ms["ours@x"]["auc"] = {"points+lines": [10.0, 40.0, auc_mine]}
        methods = {"ours@x": {"kind": "ours"}, "lightglue": {"kind": "lightglue"}, "lg-endpoints": {"kind": "lg-endpoints"}}
        if with_default:
            ms["ours"] = dict(ms["ours@x"], auc={"points+lines": [10.0, 40.0, auc_default]})
            methods["ours"] = {"kind": "ours"}
        return {"settings": {"methods": methods}, "datasets": {"d": {"methods": ms}}}

    g = suite.gate(res_with(59.0, 60.0), "ours@x")["d"]
    assert g["passed"] and g["checks"]["auc5"] and g["auc5_delta"] == pytest.approx(-1.0)
    g = suite.gate(res_with(58.9, 60.0), "ours@x")["d"]
    assert not g["passed"] and g["checks"] == {"points": True, "point_precision": True, "lines": True,
                                              "line_precision": True, "collapsed": True, "auc5": False}
    assert "auc5" not in suite.gate(res_with(10.0, 60.0), "ours")["d"]["checks"]
    md = suite.format_gate(res_with(58.9, 60.0))
    assert "-1.1 ✘" in md
    none = res_with(10.0, 0.0, with_default=False)
    assert "auc5" not in suite.gate(none, "ours@x")["d"]["checks"]
    assert "not in this run, so not checked" in suite.format_gate(none)


def test_opt_in_rule_at_its_bounds():
    # d1 at the bounds: line AP 20.0 vs 17.0 (+3.0), line precision 80.0 vs 80.0, kp+j 95 vs 100 correct (0.95x),
    # no collapse: qualifies (while failing the gate: 1.0x the lines). d2 just short on every check.
    def res_with(ap_mine, ap_ref, lines_p, kp_j, collapsed=0):
        ms = _gate_results((100, 97.0), (kp_j, 97.0), (100, 97.0), (100, lines_p), (100, 80.0), collapsed=collapsed)
        ms["ours@x"]["lines"]["ap"], ms["lg-endpoints"]["lines"]["ap"] = ap_mine, ap_ref
        return ms

    res = {"settings": {"methods": {"ours@x": {"kind": "ours"}, "lightglue": {"kind": "lightglue"},
                                    "lg-endpoints": {"kind": "lg-endpoints"}}},
           "datasets": {"d1": {"methods": res_with(20.0, 17.0, 80.0, 95)},
                        "d2": {"methods": res_with(19.9, 17.0, 79.9, 94, collapsed=1)}}}
    o = suite_gate.opt_in(res, "ours@x")
    assert o["d1"]["passed"] and o["d1"]["line_ap_gain"] == pytest.approx(3.0)
    assert o["d2"]["checks"] == {"line_ap": False, "line_precision": False, "points": False, "collapsed": False}
    assert not suite.gate(res, "ours@x", points="keypoints_j")["d1"]["passed"]
    v = suite_gate.gate_verdicts(res)["ours@x"]
    assert v["passed"]["opt_in"] is False and v["opt_in"]["d1"]["passed"]
    md = suite.format_gate(res)
    assert "| ours@x | d1 | +3.0 ✔ | +0.0 ✔ | 0.95 ✔ | 0 | yes |" in md
    assert "| ours@x | d2 | +2.9 ✘ | -0.1 ✘ | 0.94 ✘ | 1 | no |" in md
    # a failing value that rounds onto its bound is printed with the decimals that show it fails
    res["datasets"]["d2"]["methods"]["ours@x"]["lines"]["ap"] = 19.9984
    res["datasets"]["d2"]["methods"]["ours@x"]["lines"]["precision"] = 79.96
    res["datasets"]["d2"]["methods"]["ours@x"]["keypoints_j"]["correct"] = 94.999
    md = suite.format_gate(res)
    assert "| ours@x | d2 | +2.998 ✘ | -0.04 ✘ | 0.94999 ✘ | 1 | no |" in md
    assert suite_gate._mark(2.99999999, False, "+.1f", 3.0) == "+2.9999 ✘"  # cut toward -inf
    assert suite_gate._mark(3.04, True, "+.1f", 3.0) == "+3.0 ✔"


def test_line_reach_counts_the_pairs_beyond_every_matcher():
    # four pairs: p0 is matched (3 correct points by LightGlue only: below a homography's 4), p1 has no correct
    # point in a trunk column (the candidate's own 5 do not count), p2 has a correct junction match only (all-node
    # points), p3 has 4 correct points in one trunk column. Beyond every matcher: p1 alone, so the reachable GT
    # lines are 40 + 20 + 50 of 150, against the reference's 30 correct: ceiling 3.67x, AP bound 73.3 %. Below a
    # homography: p0, p1, p2, leaving p3's 50: ceiling 1.67x, AP bound 33.3 %
    def col(pts, lines=None):
        m = {"points": {"correct": pts}}
        if lines is not None:
            m["lines"] = {"correct": lines[0], "positives": lines[1]}
        return m

    per_pair = [{"methods": {"lightglue": col(3), "lg-endpoints": col(0, (25, 40)), "ours@x": col(0, (30, 40))}},
                {"methods": {"lightglue": col(0), "lg-endpoints": col(0, (0, 40)), "ours@x": col(5, (1, 40))}},
                {"methods": {"lightglue": col(0), "lg-endpoints": col(1, (5, 20)), "ours@x": col(0, (4, 20))}},
                {"methods": {"lightglue": col(2), "lg-endpoints": col(4, (0, 50)), "ours@x": col(1, (0, 50))}}]
    res = {"settings": {"methods": {}}, "datasets": {"d": {"per_pair": per_pair, "methods": {
        "lg-endpoints": {"lines": {"correct": 30, "positives": 150, "precision": 80.0, "ap": 25.0}}}}}}
    r = suite_gate.line_reach(res)["d"]
    assert (r["pairs"], r["beyond"], r["below_h"], r["positives"]) == (4, 1, 3, 150)
    assert (r["reachable"], r["reachable_h"]) == (110, 50)
    assert r["ceiling"] == pytest.approx(110 / 30) and r["ap_bound"] == pytest.approx(100 * 110 / 150)
    assert r["ceiling_h"] == pytest.approx(50 / 30) and r["ap_bound_h"] == pytest.approx(100 / 3)
    md = "\n".join(suite_gate.format_line_reach(res))
    assert "| d | 4 | 1 / 3 | 110 / 50 / 150 | 30 | 36 | 3.67 / 1.67 | 73.3 / 33.3 | 28.0 |" in md
    del res["datasets"]["d"]["methods"]["lg-endpoints"]
    assert suite_gate.line_reach(res) == {}  # no line reference: nothing to bound


def test_collapsed_rule():
    ref = [25, 19, 40, 20, 100, 0]
    mine = [12, 0, 20, 9, 49, 0]
    # 0: 12 < 12.5 yes; 1: reference below 20; 2: exactly half is not fewer; 3: 9 < 10; 4: 49 < 50; 5: no reference
    assert suite.collapsed(ref, mine) == [0, 3, 4]
    assert suite.collapsed(ref, ref) == []
    assert suite.collapsed(ref, mine, min_correct=30) == [4]
    with pytest.raises(ValueError, match="length"):
        suite.collapsed(ref, mine[:2])


def _entry(ms, kp, pts=None, lines=None):
    e = {"ms": ms, "keypoints": dict(zip(("returned", "judged", "correct", "positives"), kp, strict=True))}
    e["points"] = dict(zip(("returned", "judged", "correct", "positives"), pts or kp, strict=True))
    if lines is not None:
        e["lines"] = dict(zip(("returned", "judged", "correct", "positives"), lines, strict=True))
    return e


def test_dataset_summary_and_table_hand_case():
    from lightgluestick_lab.eval.metrics import APAccumulator

    specs = suite.parse_methods("ours,lightglue")
    per_pair = [
        {"name": "a", "methods": {"ours": _entry(10.0, (30, 28, 10, 50), (40, 37, 20, 60), (5, 4, 3, 9)),
                                  "lightglue": _entry(6.0, (30, 30, 25, 50))}},
        {"name": "b", "methods": {"ours": _entry(20.0, (30, 30, 30, 40), (35, 35, 33, 45), (7, 7, 7, 8)),
                                  "lightglue": _entry(8.0, (25, 25, 22, 40))}},
    ]
    # corner errors of the homographies (px; inf = no model)
    per_pair[0]["methods"]["ours"]["corner_error"] = {"points": 0.5, "lines": 2.0, "points+lines": 0.5}
    per_pair[1]["methods"]["ours"]["corner_error"] = {"points": 4.0, "lines": math.inf, "points+lines": 2.0}
    for r in per_pair:
        r["methods"]["lightglue"]["corner_error"] = {"points": 1.0}
    pools = {s.label: {k: APAccumulator() for k in ("points", "keypoints", "lines")} for s in specs}
    pools["ours"]["keypoints"].add(np.array([0, 1]), np.array([0.9, 0.8]), np.array([0, 5]))  # 1 of 2 positives first
    d = suite_table.dataset_summary([None, None], per_pair, pools, specs)
    # trapezoids from (0, 0): both [0.5, 2] -> 0.375 / 1, 2.25 / 3, 4.25 / 5
    assert d["methods"]["ours"]["auc"]["points+lines"] == pytest.approx([37.5, 75.0, 85.0])
    assert d["methods"]["ours"]["auc"]["lines"][-1] == pytest.approx(40.0)  # [2, inf]: 2.0 / 5
    assert set(d["methods"]["lightglue"]["auc"]) == {"points"}  # [1, 1]: (0.25 + 4) / 5 at 5 px
    ours, lg = d["methods"]["ours"], d["methods"]["lightglue"]
    assert ours["keypoints"]["returned"] == 60 and ours["keypoints"]["correct"] == 40
    assert ours["keypoints"]["precision"] == pytest.approx(100 * 40 / 58)
    assert ours["points"]["correct"] == 53 and ours["lines"]["judged"] == 11
    assert ours["keypoints"]["ap"] == pytest.approx(50.0) and ours["points"]["ap"] is None
    # pair a: lightglue 25 correct, ours 10 < 12.5 -> collapsed; pair b: 30 >= 11
    assert ours["collapsed"] == 1 and ours["collapsed_pairs"] == ["a"]
    assert lg["collapsed"] == 0 and "lines" not in lg
    assert ours["ms_mean"] == pytest.approx(15.0) and lg["ms_median"] == pytest.approx(7.0)
    res = {"settings": {"point_gt_px": {"positive": 3.0, "negative": 5.0}, "features": "aliked",
                        "max_keypoints": 2048, "max_lines": 250, "merge_radius": 3.0, "resize": None,
                        "line_detector": "opencv", "filter_threshold": 0.1, "torch_threads": 2, "device": "cpu",
                        "collapse": {"reference": "lightglue", "min_reference_correct": 20, "ratio": 0.5}},
           "datasets": {"toy": d}}
    rows = [r for r in suite.format_suite(res).splitlines() if r.startswith("| ")]
    assert rows[0] == "| " + " | ".join(suite_table.TABLE_HEAD) + " |"
    assert rows[1] == ("| toy | ours | 2 | – / 50.0 | 60 / 40 / 69.0 | 75 / 53 / 73.6 | 1 | – | 12 / 10 / 90.9 | "
                       "37.5 / 75.0 / 85.0 | 75.0 / 40.0 | 15.0 |")
    assert rows[2] == "|  | lightglue |  | – / – | 55 / 47 / 85.5 | 55 / 47 / 85.5 | ref | – | – | – | 85.0 / – | 7.0 |"


def test_image_cache_extracts_a_shared_file_once(tmp_path):
    """oxford_affine's pairs (1, k) share img1: one extraction per file, kept only while still needed."""
    a, b, c = (tmp_path / n for n in ("img1.png", "img2.png", "img3.png"))
    seen = []
    arr = np.zeros((4, 4))

    def extract(src, seg):
        seen.append(src)
        return f"wf:{Path(src).name}" if isinstance(src, (str, Path)) else "wf:array"

    cache = suite.ImageCache(extract, [(a, None), (b, None), (a, None), (c, None), (a, None)])
    assert [cache.get(a), cache.get(b), cache.get(a), cache.get(c)] == ["wf:img1.png", "wf:img2.png", "wf:img1.png",
                                                                         "wf:img3.png"]
    assert cache.get(str(a)) == "wf:img1.png" and seen == [a, b, c] and cache.calls == 3
    assert cache._kept == {}  # nothing is held after the last use
    cache.get(arr)
    cache.get(arr)  # in-memory images (synthetic pairs) are never cached
    assert cache.calls == 5 and seen[3:] == [arr, arr]


# ----------------------------------------------------------------------------- arguments
def test_parse_methods_labels_and_errors(tmp_path):
    f = tmp_path / "cand_step100.pth"
    f.write_bytes(b"x")
    specs = suite.parse_methods(f"ours,ours@aliked-lightglue-endpoints,ours@{f},nn")
    assert [s.label for s in specs] == ["ours", "ours@aliked-lightglue-endpoints", "ours@cand_step100.pth", "nn"]
    assert specs[2].weights == str(f) and specs[0].weights is None
    assert [s.points for s in suite.parse_methods("lightglue,lbd")] == [True, False]
    assert [s.lines for s in suite.parse_methods("lightglue,lbd")] == [False, True]
    for bad, needle in (("ours,sift", "unknown method"), ("nn,nn", "duplicate"), ("ours@", "needs weights"),
                        (f"ours@{tmp_path / 'missing.pth'}", "missing.pth"), ("", "no methods")):
        with pytest.raises(protocol.EvalUsageError, match=needle):
            suite.parse_methods(bad)
    with pytest.raises(protocol.EvalUsageError, match="unknown dataset"):
        suite.check_datasets("evd,scannet_sample")
    assert suite.check_datasets("evd, oxford_affine") == ("evd", "oxford_affine")


@pytest.mark.parametrize("args,needle", [
    (["--datasets", "evd,nope"], "unknown dataset(s) nope"),
    (["--methods", "ours,sift"], "unknown method 'sift'"),
    (["--max-pairs", "-3"], "--max-pairs must be a positive integer, got -3"),
    (["--max-pairs", "0"], "--max-pairs must be a positive integer, got 0"),
    (["--n-pairs", "many"], "--n-pairs must be a positive integer, got 'many'"),
    (["--methods", "ours@no/such/weights.pth"], "weights not found"),
    (["--root", "no/such/root"], "data root not found"),
    (["--frobnicate"], "unrecognized arguments"),
])
def test_cli_bad_input_exit_2_one_line(args, needle, capsys):
    from lightgluestick import cli

    assert cli.main(["eval", "suite", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lightgluestick: error:") and needle in err[0], err


# ----------------------------------------------------------------------------- one tiny run
@pytest.fixture(scope="module")
def tiny_pipeline():
    from lightgluestick.pipeline import Pipeline
    from lightgluestick.weights import WeightsNotFoundError, resolve

    try:
        resolve("aliked-lightglue")
        return Pipeline(max_keypoints=128, max_lines=30, device="cpu")
    except WeightsNotFoundError as e:
        pytest.skip(str(e))


def test_ours_at_weights_is_built_like_the_pipeline_matcher(tiny_pipeline):
    """ours@<default registry name> == ours bitwise; ours@aliked-lightglue (LightGlue converted on
    endpoints) == the lg-endpoints baseline on every point output (the line rules differ)."""
    from lightgluestick_lab.bench.matcher import synthetic_wireframe_pair

    specs = suite.parse_methods("ours,ours@aliked-lightglue-endpoints,ours@aliked-lightglue,lg-endpoints")
    fns, info = suite.build_suite_methods(specs, tiny_pipeline)
    assert info["ours"]["sha256"] == info["ours@aliked-lightglue-endpoints"]["sha256"]
    assert info["ours@aliked-lightglue"]["sha256"] == info["lg-endpoints"]["sha256"]
    th = tiny_pipeline.matcher.conf.filter_threshold
    assert {info[k]["filter_threshold"] for k in info} == {th} and info["lg-endpoints"]["line_threshold"] == th
    data = synthetic_wireframe_pair(96, 20, seed=1)
    out = {k: f(data, None, None)[0] for k, f in fns.items()}
    for key in ("matches0", "matches1", "matching_scores0", "line_matches0", "line_matching_scores0"):
        assert torch.equal(out["ours"][key], out["ours@aliked-lightglue-endpoints"][key]), key
    for key in ("matches0", "matches1", "matching_scores0", "matching_scores1"):
        assert torch.equal(out["ours@aliked-lightglue"][key], out["lg-endpoints"][key]), key
    assert (out["lg-endpoints"]["matches0"] >= 0).sum() > 10


def test_ours_at_weights_uses_the_checkpoints_calibrated_thresholds(tiny_pipeline, tmp_path):
    """ours@W runs as Pipeline(weights=W) would: W's stored (calibrated) thresholds, unless the suite's
    pipeline was given thresholds explicitly or the column sets threshold=."""
    from lightgluestick_lab.train.calibrate import write_calibrated

    w = write_calibrated("aliked-lightglue-endpoints", tmp_path / "cal.pth", 0.35, 0.55)
    specs = suite.parse_methods(f"ours@{w},ours@{w}(threshold=0.2),lg-endpoints")
    _, info = suite.build_suite_methods(specs, tiny_pipeline)
    assert info["ours@cal.pth"]["filter_threshold"] == pytest.approx(0.35)
    assert info["ours@cal.pth"]["line_filter_threshold"] == pytest.approx(0.55)
    assert info[f"ours@{w}(threshold=0.2)".replace(" ", "")]["filter_threshold"] == pytest.approx(0.2)
    assert info["lg-endpoints"]["filter_threshold"] == tiny_pipeline.matcher.conf.filter_threshold
    _, info = suite.build_suite_methods(specs[:1], tiny_pipeline, matcher_options={"filter_threshold": 0.25})
    assert info["ours@cal.pth"]["filter_threshold"] == pytest.approx(0.25)


@pytest.fixture(scope="module")
def r4_weights(tmp_path_factory):
    """The default matcher saved as weights that say they were trained on 4 px wireframes."""
    from lightgluestick.matching import LightGlueStick, save_checkpoint

    path = tmp_path_factory.mktemp("r4") / "r4.pth"
    return save_checkpoint(LightGlueStick(features="aliked"), path, meta={"frontend": {"merge_radius": 4.0}})


def test_ours_at_weights_gets_wireframes_at_its_trained_merge_radius(tiny_pipeline, r4_weights):
    """ours@W is judged on the wireframes Pipeline(weights=W) builds: at the merge radius W was trained
    with (here 4 px), the other columns at the pipeline's; a radius given to the suite's pipeline holds
    for every column."""
    specs = suite.parse_methods(f"ours,ours@{r4_weights},ours@aliked-lightglue-endpoints,lg-endpoints")
    fns, _ = suite.build_suite_methods(specs, tiny_pipeline)
    r = suite.method_radii(specs, fns, tiny_pipeline)
    base = tiny_pipeline.merge_radius
    assert base == 3.0 and r == {"ours": base, "ours@r4.pth": 4.0,
                                 "ours@aliked-lightglue-endpoints": base, "lg-endpoints": base}
    assert set(suite.method_radii(specs, fns, tiny_pipeline, radius_given=True).values()) == {base}
    variants = suite.frontend_variants(tiny_pipeline, r.values())
    assert list(variants) == [base, 4.0] and variants[base] is tiny_pipeline
    other = variants[4.0]
    assert other.matcher is tiny_pipeline.matcher and other.merge_radius == 4.0
    assert other.frontend.config == dataclasses.replace(tiny_pipeline.frontend.config, merge_radius=4.0)
    assert tiny_pipeline.merge_radius == base  # untouched


def test_suite_runs_each_column_on_its_own_wireframes(data_dir, tiny_pipeline, tmp_path, r4_weights):
    from lightgluestick.pipeline import Pipeline

    res = suite.run_suite(methods=f"ours,ours@{r4_weights}", datasets="oxford_affine", root=data_dir,
                          max_pairs=1, pipeline=tiny_pipeline, progress=False)
    d = res["datasets"]["oxford_affine"]
    assert d["images_extracted"] == 4  # two images at 3 px, two at 4 px
    info = res["settings"]["methods"]
    assert info["ours"]["merge_radius"] == 3.0 and info["ours@r4.pth"]["merge_radius"] == 4.0
    assert info["lightglue"]["merge_radius"] == 3.0
    row = d["per_pair"][0]
    pair = suite._load_pairs("oxford_affine", data_dir, 1, 0, 1)[0]
    user = Pipeline(weights=str(r4_weights), max_keypoints=128, max_lines=30, device="cpu")
    assert user.merge_radius == 4.0
    wf0, wf1 = user.extract(str(pair.image0_path)), user.extract(str(pair.image1_path))
    assert row["frontends"]["merge_radius=4"]["junctions"] == [wf0.num_junctions, wf1.num_junctions]
    assert row["frontends"]["merge_radius=4"]["nodes"] == [wf0.num_nodes, wf1.num_nodes]
    assert row["junctions"] != row["frontends"]["merge_radius=4"]["junctions"]  # the radius changes the graph
    assert "ours@r4.pth at 4 px" in res["markdown"]


@pytest.mark.slow
def test_suite_end_to_end_tiny(data_dir, tiny_pipeline, tmp_path):
    res = suite.run_suite(methods="ours,lg-endpoints,ours@aliked-lightglue,nn",
                          datasets="oxford_affine,synthetic_large_rotation", root=data_dir, n_pairs=1, max_pairs=1,
                          out=tmp_path, pipeline=tiny_pipeline, progress=False)
    assert list(res["datasets"]) == ["oxford_affine", "synthetic_large_rotation"]
    assert res["datasets"]["oxford_affine"]["images_extracted"] == 2
    methods = ["ours", "lg-endpoints", "ours@aliked-lightglue", "nn", "lightglue"]  # lightglue added as reference
    saved = json.loads((tmp_path / "suite.json").read_text())
    assert (tmp_path / "suite.md").read_text() == res["markdown"] == saved["markdown"]
    st = saved["settings"]
    assert st["max_keypoints"] == 128 and st["max_lines"] == 30 and st["resize"] == tiny_pipeline.resize == 1280
    assert st["filter_threshold"] == tiny_pipeline.matcher.conf.filter_threshold
    assert list(st["methods"]) == methods and st["methods"]["ours"]["file"] == "aliked_lightglue_endpoints.pth"
    for name, d in saved["datasets"].items():
        assert d["num_pairs"] == 1 and list(d["methods"]) == methods
        m = d["methods"]
        for label in methods:
            assert {"ms_mean", "ms_median", "points", "keypoints", "collapsed"} <= set(m[label]), (name, label)
            assert ("lines" in m[label]) == (label != "lightglue")
        for kind in ("points", "keypoints"):  # the converted LightGlue and the baseline: the same point matches
            assert m["ours@aliked-lightglue"][kind] == m["lg-endpoints"][kind], (name, kind)
        assert m["lightglue"]["keypoints"]["returned"] == m["lightglue"]["points"]["returned"]  # no junctions
        # homography AUC of every method and kind it can: points for all but LBD, lines for all but LightGlue
        for label in methods:
            kinds = {"points"} | ({"lines", "points+lines"} if label != "lightglue" else set())
            assert set(m[label]["auc"]) == kinds, (name, label)
            assert all(len(v) == 3 and 0 <= v[0] <= v[1] <= v[2] <= 100 for v in m[label]["auc"].values())
        row = d["per_pair"][0]["methods"]["ours@aliked-lightglue"]
        assert row["corner_error"]["points"] == d["per_pair"][0]["methods"]["lg-endpoints"]["corner_error"]["points"]
    assert st["homography_auc"] == {"ransac_threshold_px": 2.0, "thresholds_px": [1.0, 3.0, 5.0],
                                    "kinds": ["points", "lines", "points+lines"]}
    verdicts = json.loads((tmp_path / "gate.json").read_text())
    assert set(verdicts) == {"ours", "ours@aliked-lightglue"}
    assert set(verdicts["ours"]["keypoints"]) == {"oxford_affine", "synthetic_large_rotation"}
    assert verdicts["ours"]["passed"]["keypoints_j"] == all(
        r["passed"] for r in suite.gate(saved, "ours", "keypoints_j").values())
    table, gate_md = res["markdown"].split("\nGate: ")
    rows = [r for r in table.splitlines() if r.startswith("| ")]
    assert len(rows) == 1 + 2 * len(methods) and rows[1].startswith("| oxford_affine | ours | 1 |")
    # the gate and the opt-in tables of the two "ours" columns (2 datasets + the verdict each), then the line reach
    gate_md, rest = gate_md.split("\nOpt-in rule")
    opt_md, reach_md = rest.split("\nLine reach")
    for part in (gate_md, opt_md):
        rows_ = [r for r in part.splitlines() if r.startswith(("| ours", "| **ours"))]
        assert len(rows_) == 2 * 3 and rows_[2].startswith("| **ours** | **every dataset** |")
    assert set(verdicts["ours"]["opt_in"]) == {"oxford_affine", "synthetic_large_rotation"}
    reach = suite_gate.line_reach(saved)
    assert set(reach) == {"oxford_affine", "synthetic_large_rotation"}
    for name, r in reach.items():
        assert (f"| {name} | 1 | {r['beyond']} / {r['below_h']} | {r['reachable']} / {r['reachable_h']} / "
                f"{r['positives']} |") in reach_md
    lg = m["lightglue"]  # LightGlue returns no junction: its two keypoint counts agree
    assert {k: lg["keypoints"][k] for k in lg["keypoints_j"]} == lg["keypoints_j"]
    assert m["ours"]["keypoints_j"]["correct"] >= m["ours"]["keypoints"]["correct"]
    from lightgluestick_lab.eval.datasets import synthetic_large_rotation

    drawn = synthetic_large_rotation(data_dir / "line_images", n_pairs=1)[0]
    row = saved["datasets"]["synthetic_large_rotation"]["per_pair"][0]
    assert row["name"] == drawn.name and row["angle"] == pytest.approx(drawn.meta["angle"])
