"""eval.protocol / homography / pose / report: pooled statistics, tables, command-line errors, and small end-to-end runs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from lightgluestick.cli import main
from lightgluestick_lab.baselines import lbd_available
from lightgluestick_lab.eval import homography, pose, protocol, report
from lightgluestick_lab.eval.datasets import LineGT
from lightgluestick_lab.eval.metrics import APAccumulator

needs_lbd = pytest.mark.skipif(not lbd_available(), reason="the LBD baseline needs OpenCV's contrib modules "
                               "(cv2.line_descriptor); opencv-python has none")


def test_add_scored_matches_hand_case():
    # 4 predictions ranked 0.9 (TP), 0.8 (FP), 0.7 (TP), 0.1 (FP); 4 positives in all
    acc = APAccumulator()
    protocol.add_scored_matches(acc, np.array([0.8, 0.9, 0.1, 0.7]), np.array([False, True, False, True]), 4)
    r = acc.compute()
    assert r["num_pos"] == 4 and r["num_pred"] == 4 and r["num_tp"] == 2
    assert r["precision"] == pytest.approx(50.0) and r["recall"] == pytest.approx(50.0)
    # VOC all-points: recall 0.25 at precision 1, recall 0.5 at precision 2/3 -> 0.25 + 0.25 * 2/3
    assert r["ap"] == pytest.approx(100 * (0.25 + 0.25 * 2 / 3))


def test_benchmark_lines_mapped_to_benchmark_rows():
    seg = np.zeros((5, 2, 2))
    gt = LineGT("lsd", seg, seg, [(np.array([3]), np.array([1])), (np.array([4]), np.array([0, 2]))],
                np.array([[3, 1], [4, 0], [4, 2]]), 2)

    class _Im:  # wireframe line l corresponds to benchmark row bench_index[l]
        def __init__(self, idx):
            self.bench_index = np.array(idx)

    acc = APAccumulator()
    lm = np.array([1, 0, -1])  # wf line 0 (row 3) -> wf line 1 of image 1 (row 1): correct
    ls = np.array([0.9, 0.5, 0.0])  # wf line 1 (row 4) -> wf line 0 (row 4): wrong
    homography._add_benchmark_lines(acc, lm, ls, _Im([3, 4, 0]), _Im([4, 1]), gt)
    r = acc.compute()
    assert (r["num_tp"], r["num_pred"], r["num_pos"]) == (1, 2, 2)


def test_scale_matrix_inverts_unscale_points():
    from lightgluestick.io import unscale_points

    s = (0.5, 0.25)
    p = torch.tensor([[10.0, 20.0], [0.0, 0.0], [-0.5, 3.25]], dtype=torch.float64)
    q = np.concatenate([p.numpy(), np.ones((3, 1))], 1) @ protocol.scale_matrix(s).T
    back = unscale_points(torch.from_numpy(q[:, :2]), s)
    np.testing.assert_allclose(back.numpy(), p.numpy(), atol=1e-12)
    H = np.array([[1.1, 0.02, 5.0], [0.01, 0.9, -3.0], [1e-4, 2e-5, 1.0]])
    Hs = protocol.scaled_h(H, s, (0.5, 0.5))
    x0 = np.array([100.0, 50.0, 1.0])
    x1 = H @ x0
    y0, y1 = protocol.scale_matrix(s) @ x0, protocol.scale_matrix((0.5, 0.5)) @ (x1 / x1[2])
    y = Hs @ y0
    np.testing.assert_allclose(y[:2] / y[2], y1[:2], atol=1e-9)


def test_format_markdown_hand_results():
    res = {"dataset": "toy", "num_pairs": 2, "config": {"ransac_threshold": 2.0}, "methods": {
        "nn": {"points": {"precision": 80.0, "recall": 50.0, "ap": 45.25}, "keypoints": {"ap": 61.04}, "ms": 1.5,
               "auc": {"points": [10.0, 20.0, 30.0]}},
        "lbd": {"lines": {"precision": 70.0, "recall": float("nan"), "ap": 12.0}, "ms": 3.0,
                "auc": {"lines": [1.0, 2.0, 3.0]}},
    }}
    md = report.format_markdown(res)
    rows = [r for r in md.splitlines() if r.startswith("| ")]
    assert rows[0].startswith("| method | pt P | pt R | pt AP | kp AP | line P | line R | line AP")
    assert rows[1] == "| nn | 80.0 | 50.0 | 45.2 | 61.0 | – | – | – | 10.0/20.0/30.0 | – | – | 1.5 |"
    assert rows[2] == "| lbd | – | – | – | – | 70.0 | – | 12.0 | – | 1.0/2.0/3.0 | – | 3.0 |"


def test_keypoint_only_hand_case():
    """Image 0: 2 junctions + 3 keypoints, image 1: 1 junction + 3 keypoints (node index = 1 + keypoint)."""
    pred = np.array([0, -1, 3, 0, -1])  # junction rows dropped; kp0 -> node 3 = kp 2; kp1 -> junction 0
    gt_kp = np.array([2, 1, -1])
    p, g = homography.keypoint_only(pred, gt_kp, j0=2, j1=1)
    assert p[0] == 2 and p[2] == -1 and g.tolist() == [2, 1, -1]
    assert p[1] >= 0 and p[1] not in (0, 1, 2)  # kept as a prediction, equal to no keypoint label
    acc = APAccumulator()
    acc.add(p, np.array([0.9, 0.8, 0.0]), g)
    r = acc.compute()
    assert (r["num_pred"], r["num_tp"], r["num_pos"]) == (2, 1, 2)
    assert r["ap"] == pytest.approx(50.0)  # P = 1 at R = 0.5, then the wrong match adds no recall
    with pytest.raises(ValueError, match="keypoint rows"):
        homography.keypoint_only(pred, gt_kp[:2], j0=2, j1=1)


def test_check_methods():
    assert protocol.check_methods("ours, nn") == ("ours", "nn")
    with pytest.raises(protocol.EvalUsageError, match="unknown method"):
        protocol.check_methods("ours,sift")
    with pytest.raises(protocol.EvalUsageError, match="duplicate"):
        protocol.check_methods(["nn", "nn"])


def test_cli_errors_exit_2(tmp_path, capsys):
    assert main(["eval", "homography", "--dataset", "nope"]) == 2
    assert "unknown dataset 'nope'" in capsys.readouterr().err
    assert main(["eval", "homography", "--dataset", "oxford_affine", "--methods", "ours,sift"]) == 2
    assert "unknown method" in capsys.readouterr().err
    missing = tmp_path / "no_such_folder"
    assert main(["eval", "homography", "--dataset", "oxford_affine", "--root", str(missing)]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and len(err.strip().splitlines()) == 1
    assert main(["eval", "pose", "--root", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err
    assert main(["eval", "homography", "--max-keypoints", "many"]) == 2
    assert "--max-keypoints must be an integer, got 'many'" in capsys.readouterr().err


def test_pose_needs_calibration(tmp_path):
    from lightgluestick_lab.eval.datasets import EvalPair

    pairs = [EvalPair("a", tmp_path / "a.png", tmp_path / "b.png", H_0to1=np.eye(3))]
    with pytest.raises(protocol.EvalUsageError, match="intrinsics"):
        pose.evaluate_pose(pairs, pipeline=object())


# ----------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def small_pipeline():
    from lightgluestick.pipeline import Pipeline
    from lightgluestick.weights import WeightsNotFoundError

    torch.manual_seed(0)
    try:
        return Pipeline(max_keypoints=256, max_lines=50, device="cpu")
    except WeightsNotFoundError as e:
        pytest.skip(str(e))


@pytest.mark.slow
@needs_lbd
def test_homography_end_to_end_oxford(data_dir, small_pipeline, tmp_path):
    root = data_dir / "oxford_affine"
    res = homography.evaluate_homography("oxford_affine", root=root, methods=protocol.METHODS, out=tmp_path,
                                  pipeline=small_pipeline, max_pairs=2, progress=False)
    assert res["num_pairs"] == 2 and [r["name"] for r in res["per_pair"]] == ["bikes/1-2", "bikes/1-3"]
    m = res["methods"]
    assert set(m) == set(protocol.METHODS)
    for name, r in m.items():
        assert r["ms"] > 0
        if name != "lbd":
            assert 0 <= r["points"]["precision"] <= 100 and 0 <= r["points"]["ap"] <= 100
        else:
            assert "points" not in r and set(r["auc"]) == {"lines"}
        if name != "lightglue":
            assert 0 <= r["lines"]["recall"] <= 100
        else:
            assert "lines" not in r
    # bikes 1-2 / 1-3 are mild blur: every learned matcher finds the homography within 5 px
    for name in ("ours", "lg-endpoints", "lightglue"):
        assert m[name]["points"]["precision"] > 80, name
        assert m[name]["auc"]["points"][2] > 50, name
    assert m["ours"]["lines"]["precision"] > 50
    # keypoint-only metrics: every point method on the same keypoint GT; ours and LG+Endpoints run one
    # model here (the converted init or the trained one) so only their counts of positives must agree
    kp = {n: m[n]["keypoints"] for n in ("ours", "lg-endpoints", "lightglue", "nn")}
    assert len({r["num_positives"] for r in kp.values()}) == 1
    assert 0 < kp["ours"]["num_positives"] < m["ours"]["points"]["num_positives"]
    # the points-only LightGlue cannot find the junction positives: on keypoints alone its recall rises
    assert kp["lightglue"]["recall"] > m["lightglue"]["points"]["recall"]
    assert (tmp_path / "pr_points.png").is_file() and (tmp_path / "pr_lines.png").is_file()
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["methods"]["nn"]["points"]["ap"] == pytest.approx(m["nn"]["points"]["ap"])
    assert (tmp_path / "table.md").read_text() == res["markdown"]
    assert res["markdown"].count("\n| ") == len(protocol.METHODS) + 1  # header + one row per method


@pytest.mark.slow
@needs_lbd
def test_line_benchmark_and_pose_end_to_end(data_dir, small_pipeline):
    root = data_dir / "line_matching_benchmark"
    from lightgluestick_lab.eval.datasets import line_matching_benchmark

    pairs = [p for p in line_matching_benchmark(root) if p.name == "shop_scale"]
    res = homography.evaluate_homography(pairs, methods=("nn", "lbd"), pipeline=small_pipeline, progress=False,
                                  max_given_lines=200)
    for name in ("nn", "lbd"):
        lines = res["methods"][name]["lines"]
        assert lines["num_positives"] == pairs[0].gt_line_matches.num_gt  # the benchmark's own count
        assert lines["num_correct"] <= lines["num_predicted"]
    # pose through a homography, in a resized frame (intrinsics rescaled): finite errors in [0, 180]
    old = small_pipeline.resize
    small_pipeline.resize = 640
    try:
        res = pose.evaluate_pose("scannet_sample", root=data_dir / "scannet_sample", methods=("nn",),
                                pipeline=small_pipeline, max_pairs=1, progress=False)
    finally:
        small_pipeline.resize = old
    err = res["per_pair"][0]["nn"]
    for k in protocol.RANSAC_KINDS:
        assert 0 <= err[f"err_{k}"] <= 180 and math.isfinite(err[f"err_{k}"])
    assert "pose AUC@5/10/20°" in res["markdown"]
