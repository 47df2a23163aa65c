"""bench adaptivity: the choice rule on hand-made suite results, method options of the suite."""

from __future__ import annotations

import json

import pytest

from lightgluestick_lab.bench import adaptivity as A
from lightgluestick_lab.eval import suite
from lightgluestick_lab.eval.protocol import EvalUsageError


def _method(ap_pts, ap_lines, ms, layers=9.0, kept=1.0):
    return {"ms_mean": ms, "points": {"ap": ap_pts, "precision": 90.0}, "keypoints": {"ap": ap_pts, "precision": 90.0},
            "lines": {"ap": ap_lines, "precision": 80.0}, "layers_mean": layers, "node_layers_mean": kept}


def _results(cells):
    """cells: {dataset: {(depth, width): (point AP, line AP, ms)}}"""
    return {"task": "suite", "settings": {"elapsed_s": 1.0}, "datasets": {
        name: {"num_pairs": 2, "methods": {A.config_label(d, w): _method(*v) for (d, w), v in c.items()}}
        for name, c in cells.items()}}


def test_choice_rule_takes_the_fastest_setting_within_the_tolerance_on_every_dataset():
    off, grid = A.OFF, [(A.OFF, A.OFF), (0.95, A.OFF), (0.9, A.OFF)]
    res = _results({
        "a": {(off, off): (80.0, 50.0, 100.0), (0.95, off): (79.6, 51.0, 60.0), (0.9, off): (79.0, 50.0, 40.0)},
        "b": {(off, off): (60.0, 40.0, 100.0), (0.95, off): (59.7, 39.6, 50.0), (0.9, off): (60.0, 40.0, 45.0)},
    })
    s = A.summarise(res, grid, ap_tolerance=0.5)
    # 0.9 is fastest but drops point AP by 1.0 on "a"; 0.95 drops at most 0.4 (line AP on b) and is next fastest
    assert s["passing"] == [A.config_label(off, off), A.config_label(0.95, off)]
    assert s["chosen"]["depth_confidence"] == 0.95
    assert s["chosen"]["ms_ratio"] == pytest.approx((60 * 2 + 50 * 2) / 400)
    assert s["rows"][2]["worst_ap_drop"] == pytest.approx(1.0)
    # a gain is never a drop; with a tighter tolerance nothing but off passes
    assert A.summarise(res, grid, ap_tolerance=0.3)["chosen"]["label"] == A.config_label(off, off)
    assert "chosen: depth_confidence = 0.95" in A.format_table(s)
    with pytest.raises(ValueError, match="off, off"):
        A.summarise(res, grid[1:])


def test_grid_parsing_and_merging_runs(tmp_path):
    assert A.parse_grid("off,0.9, 0.95", "--depths") == (-1.0, 0.9, 0.95)
    for bad in ("", "0.9,0.9", "1.5", "x"):
        with pytest.raises(ValueError):
            A.parse_grid(bad, "--depths")
    r1 = _results({"a": {(A.OFF, A.OFF): (1.0, 1.0, 1.0)}})
    r2 = _results({"b": {(A.OFF, A.OFF): (2.0, 2.0, 2.0)}})
    for name, r in (("r1", r1), ("r2", r2)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "suite.json").write_text(json.dumps(r))
    merged = A.merge_runs([str(tmp_path / "r1"), str(tmp_path / "r2")])
    assert list(merged["datasets"]) == ["a", "b"] and merged["settings"]["elapsed_s"] == 2.0
    with pytest.raises(ValueError, match="more than one run"):
        A.merge_runs([str(tmp_path / "r1"), str(tmp_path / "r1")])


def test_suite_method_options():
    specs = suite.parse_methods("ours,ours(depth=0.95;width=0.99),lightglue")
    assert specs[1].kind == "ours" and specs[1].weights is None
    assert specs[1].options == (("depth_confidence", 0.95), ("width_confidence", 0.99))
    assert specs[1].label == "ours(depth=0.95;width=0.99)"
    for bad, msg in (("ours(depth=2)", "-1 \\(off\\) or in"), ("nn(depth=0.9)", "only ours"),
                     ("ours(foo=1)", "unknown option"), ("ours(depth)", "key=value"), ("ours(depth=0.9", "trailing")):
        with pytest.raises(EvalUsageError, match=msg):
            suite.parse_methods(bad)


def test_suite_lightglue_baselines_take_their_adaptive_options():
    specs = suite.parse_methods("lightglue,lightglue(depth=0.95;width=0.99),lg-endpoints(depth=0.95)")
    assert [s.kind for s in specs] == ["lightglue", "lightglue", "lg-endpoints"]
    assert specs[1].options == (("depth_confidence", 0.95), ("width_confidence", 0.99))
    assert specs[1].label == "lightglue(depth=0.95;width=0.99)" and specs[1].weights is None
    for bad, msg in (("lg-endpoints(width=0.99)", "takes only depth_confidence"),
                     ("lightglue(threshold=0.2)", "takes only depth_confidence, width_confidence")):
        with pytest.raises(EvalUsageError, match=msg):
            suite.parse_methods(bad)
    from lightgluestick.pipeline import Pipeline

    pipe = Pipeline(max_keypoints=16, max_lines=4, device="cpu")
    fns, info = suite.build_suite_methods(specs[:2], pipe)
    net = fns["lightglue(depth=0.95;width=0.99)"].fn.net
    assert (net.conf.depth_confidence, net.conf.width_confidence) == (0.95, 0.99)
    assert fns["lightglue"].fn.net.conf.depth_confidence == -1
    assert info["lightglue(depth=0.95;width=0.99)"]["depth_confidence"] == 0.95


def test_suite_options_build_a_copy_with_those_options():
    from lightgluestick.pipeline import Pipeline

    pipe = Pipeline(max_keypoints=16, max_lines=4, device="cpu")
    fns, info = suite.build_suite_methods(suite.parse_methods("ours,ours(depth=0.95;width=0.99)"), pipe)
    fast = fns["ours(depth=0.95;width=0.99)"].fn
    assert fast is not pipe.matcher and fns["ours"].fn is pipe.matcher
    assert (fast.conf.depth_confidence, fast.conf.width_confidence) == (0.95, 0.99)
    assert pipe.matcher.conf.depth_confidence == -1 and pipe.matcher.conf.width_confidence == -1  # untouched
    assert info["ours(depth=0.95;width=0.99)"]["depth_confidence"] == 0.95


def test_bench_adaptivity_weights_option_is_checked_before_any_work(tmp_path, capsys):
    assert A.main(["--weights", str(tmp_path / "missing.pth"), "--datasets", "evd"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench adaptivity: error: --weights") and "missing.pth" in err[0]


def test_bench_adaptivity_runs_the_grid_with_the_given_weights(monkeypatch, tmp_path, capsys):
    """``--weights`` reaches the suite's pipeline (the grid cells are that matcher's), and the header names it."""
    seen = {}

    def fake_run_suite(**kw):
        seen.update(kw)
        r = _results({"a": {(A.OFF, A.OFF): (80.0, 50.0, 100.0), (0.95, A.OFF): (80.0, 50.0, 60.0)}})
        r["settings"]["methods"] = {A.config_label(A.OFF, A.OFF): {"name": None, "file": "mine.pth"}}
        return r

    monkeypatch.setattr(suite, "run_suite", fake_run_suite)
    w = tmp_path / "mine.pth"
    w.write_bytes(b"x")
    assert A.main(["--weights", str(w), "--depths", "off,0.95", "--widths", "off", "--no-progress"]) == 0
    assert seen["pipeline_kwargs"] == {"weights": str(w)}
    out = capsys.readouterr().out
    assert "weights mine.pth" in out and "chosen: depth_confidence = 0.95" in out
