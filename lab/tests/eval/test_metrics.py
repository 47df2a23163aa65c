"""Metrics (docs/reference.md §3) on tiny hand-computed cases."""

import math

import numpy as np
import pytest
import torch

from lightgluestick_lab.eval.metrics import (
    APAccumulator,
    average_precision,
    error_auc,
    homography_auc,
    match_precision_recall,
    pose_auc,
    pose_error,
)

# Pair A: the entry with GT -2 (index 3) is dropped. Kept: gt [0, 1, -1, 2], pred [0, 2, 1, -1].
#   GT positives: 3. Predicted: entry 0 (TP, 0.9), entry 1 (wrong index: FP, 0.8),
#   entry 2 (GT unmatched: FP, 0.3). precision 1/3, recall 1/3.
PA = dict(pred=[0, 2, 1, 0, -1], scores=[0.9, 0.8, 0.3, 0.95, 0.1], gt=[0, 1, -1, -2, 2])
# Pair B: 1 GT positive, predicted correctly (0.5); the unmatched entry has a high score but no
#   prediction, so it does not count. precision 1, recall 1.
PB = dict(pred=[3, -1], scores=[0.5, 0.99], gt=[3, -1])
# Pooled: 4 positives; ranked 0.9 TP, 0.8 FP, 0.5 TP, 0.3 FP
#   recall    .25 .25 .50 .50
#   precision 1   .5  2/3 .5   -> envelope 1, 2/3, 2/3, .5
#   AP = .25 * 1 + .25 * 2/3 + .5 * 0 = 5/12 = 41.666..%
AP_AB = 100 * 5 / 12


def test_precision_recall_hand_computed():
    p, r = match_precision_recall(np.array(PA["pred"]), np.array(PA["gt"]))
    assert p == pytest.approx(1 / 3) and r == pytest.approx(1 / 3)
    p, r = match_precision_recall(torch.tensor(PB["pred"]), torch.tensor(PB["gt"]))
    assert (p, r) == (1.0, 1.0)
    # batched [B, N] gives per-row values; no prediction -> precision NaN, recall 0
    pred = torch.tensor([[0, 1, -1], [-1, -1, -1]])
    gt = torch.tensor([[0, 2, 1], [0, -1, -2]])
    p, r = match_precision_recall(pred, gt)
    np.testing.assert_allclose(p, [0.5, np.nan])
    np.testing.assert_allclose(r, [1 / 3, 0.0])
    # no GT positive -> recall NaN
    p, r = match_precision_recall(np.array([1, -1]), np.array([-1, -2]))
    assert p == 0.0 and math.isnan(r)


def test_ap_accumulator_hand_computed():
    acc = APAccumulator()
    acc.add(torch.tensor(PA["pred"]), torch.tensor(PA["scores"]), torch.tensor(PA["gt"]))
    acc.add(np.array(PB["pred"]), np.array(PB["scores"]), np.array(PB["gt"]))
    out = acc.compute()
    assert out["ap"] == pytest.approx(AP_AB)
    assert out["precision"] == pytest.approx(50.0) and out["recall"] == pytest.approx(50.0)
    assert (out["num_pos"], out["num_pred"], out["num_tp"], out["num_pairs"]) == (4, 4, 2, 2)
    np.testing.assert_allclose(out["curve"]["recall"], [25, 25, 50, 50])
    np.testing.assert_allclose(out["curve"]["precision"], [100, 50, 200 / 3, 50])
    np.testing.assert_allclose(out["curve"]["scores"], [0.9, 0.8, 0.5, 0.3])
    # the function form, pooled over a list of pairs, and a [B, N] batch give the same
    ap = average_precision([PA["scores"], PB["scores"]], [np.array(PA["pred"]), np.array(PB["pred"])],
                           [np.array(PA["gt"]), np.array(PB["gt"])])
    assert ap == pytest.approx(AP_AB)
    # order of the pairs does not matter
    acc2 = APAccumulator()
    acc2.add(np.array(PB["pred"]), np.array(PB["scores"]), np.array(PB["gt"]))
    acc2.add(np.array(PA["pred"]), np.array(PA["scores"]), np.array(PA["gt"]))
    assert acc2.compute()["ap"] == pytest.approx(AP_AB)


def test_ap_ranking_matters_and_limits():
    # perfect ranking: TP 0.9, TP 0.8, FP 0.1 of 2 positives -> AP 100
    gt = np.array([0, 1, -1])
    pred = np.array([0, 1, 2])
    assert average_precision(np.array([0.9, 0.8, 0.1]), pred, gt) == pytest.approx(100.0)
    # the FP ranked first: recall .5 at precision .5, 1 at 2/3 -> envelope 2/3 twice -> 66.67
    assert average_precision(np.array([0.9, 0.8, 0.95]), pred, gt) == pytest.approx(200 / 3)
    # nothing predicted -> AP 0, precision NaN; no GT positive -> AP NaN
    out = APAccumulator()
    out.add(np.array([-1, -1]), np.zeros(2), np.array([0, 1]))
    res = out.compute()
    assert res["ap"] == 0.0 and math.isnan(res["precision"]) and res["recall"] == 0.0
    assert math.isnan(average_precision(np.ones(2), np.array([0, 1]), np.array([-1, -2])))
    # batched [B, N] equals two separate pairs
    acc = APAccumulator()
    acc.add(np.array([[0, 2], [1, -1]]), np.array([[0.9, 0.8], [0.7, 0.0]]), np.array([[0, 1], [1, -1]]))
    ap2 = average_precision([[0.9, 0.8], [0.7, 0.0]], [np.array([0, 2]), np.array([1, -1])],
                            [np.array([0, 1]), np.array([1, -1])])
    assert acc.compute()["ap"] == pytest.approx(ap2) and acc.num_pairs == 2


def test_ap_bad_inputs_and_not_modified():
    acc = APAccumulator()
    pred, scores, gt = torch.tensor([0, 1]), torch.tensor([0.5, 0.4]), torch.tensor([0, -2])
    c = [t.clone() for t in (pred, scores, gt)]
    acc.add(pred, scores, gt)
    assert all(torch.equal(a, b) for a, b in zip((pred, scores, gt), c, strict=True))
    with pytest.raises(ValueError, match="shape"):
        acc.add(np.array([0, 1]), np.array([0.5]), np.array([0, 1]))
    with pytest.raises(ValueError, match="shape"):
        acc.add(np.array([0, 1]), np.array([0.5, 0.1]), np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="-2 is for GT only"):
        acc.add(np.array([0, -2]), np.array([0.5, 0.1]), np.array([0, 1]))
    with pytest.raises(TypeError, match="integer"):
        acc.add(np.array([0.0, 1.0]), np.array([0.5, 0.1]), np.array([0, 1]))
    with pytest.raises(ValueError, match="finite"):
        acc.add(np.array([0, 1]), np.array([np.nan, 0.1]), np.array([0, 1]))
    with pytest.raises(ValueError, match="< -2"):
        match_precision_recall(np.array([0]), np.array([-3]))


def test_error_auc_hand_computed():
    # sorted errors 0.5, 2, 4, inf; recall .25 .5 .75 1; curve from (0, 0)
    # t=1: points (0,0) (.5,.25) (1,.25): area .0625 + .125 = .1875
    # t=3: + (2,.5) (3,.5): .0625 + 1.5*.375 + .5 = 1.125 -> /3 = .375
    # t=5: (0,0) (.5,.25) (2,.5) (4,.75) (5,.75): .0625+.5625+1.25+.75 = 2.625 -> /5 = .525
    out = error_auc([0.5, 2.0, float("inf"), 4.0], (1, 3, 5))
    assert out["auc@1"] == 0.1875 and out["auc@3"] == 0.375 and out["auc@5"] == 0.525
    assert out["mAA"] == pytest.approx((0.1875 + 0.375 + 0.525) / 3)
    # rounding to 4 decimals: one error of 1/3 at t = 1 -> area 1/6 + 2/3 = 5/6 -> 0.8333
    assert error_auc(np.array([1 / 3]), [1])["auc@1"] == 0.8333
    # an error equal to the threshold is outside it (searchsorted left): [1] at t=1 -> 0
    assert error_auc([1.0], [1])["auc@1"] == 0.0
    # limits; None and NaN are failures
    assert error_auc(torch.zeros(3), [1, 2])["auc@2"] == 1.0
    assert error_auc([None, float("nan")], [5])["auc@5"] == 0.0
    assert pose_auc([0.0, float("inf")]) == {"auc@5": 0.5, "auc@10": 0.5, "auc@20": 0.5, "mAA": 0.5}
    with pytest.raises(ValueError, match="empty"):
        error_auc([], [1])
    with pytest.raises(ValueError, match="non-negative"):
        error_auc([-1.0], [1])
    with pytest.raises(ValueError, match="thresholds"):
        error_auc([1.0], [0])


def test_homography_auc_corner_error():
    Hgt = np.eye(3)
    shift2 = np.array([[1.0, 0, 2.0], [0, 1, 0], [0, 0, 1]])  # every corner moves 2 px
    shift_y6 = np.array([[1.0, 0, 0], [0, 1, 6.0], [0, 0, 1]])  # 6 px
    out = homography_auc([shift2, np.eye(3), None, shift_y6], [Hgt] * 4, (640, 480))
    np.testing.assert_allclose(out["errors"], [2.0, 0.0, np.inf, 6.0])
    # sorted 0, 2, 6, inf; t=1: (0,0)(0,.25)(1,.25) -> .25; t=3: (2,.5)(3,.5) -> (.25*2 + .375*... )
    # t=3: points (0,0) (0,.25) (2,.5) (3,.5): 0 + 2*.375 + .5 = 1.25 -> /3 = .4167
    # t=5: (0,0) (0,.25) (2,.5) (5,.5): .75 + 1.5 = 2.25 -> /5 = .45
    assert (out["auc@1"], out["auc@3"], out["auc@5"]) == (0.25, 0.4167, 0.45)
    assert out["median_error"] == 4.0
    # a [P, 3, 3] tensor with a NaN estimate (failure) works the same
    est = torch.tensor(np.stack([shift2, np.eye(3), np.full((3, 3), np.nan), shift_y6]))
    out2 = homography_auc(est, torch.tensor(np.stack([Hgt] * 4)), torch.tensor([640.0, 480.0]))
    np.testing.assert_allclose(out2["errors"], out["errors"])
    with pytest.raises(ValueError, match="pairs"):
        homography_auc([np.eye(3)], [np.eye(3)] * 2, (10, 10))


def test_pose_error():
    a = math.radians(10.0)
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    t = np.array([1.0, 0, 0])
    assert pose_error(Rz, t, np.eye(3), t) == pytest.approx(10.0)
    # translation 30 degrees off dominates; the sign of t is ignored (min(e, 180 - e))
    t30 = np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
    assert pose_error(np.eye(3), -3 * t30, np.eye(3), t) == pytest.approx(30.0)
    assert pose_error(None, None, np.eye(3), t) == float("inf")
    errs = [pose_error(Rz, t, np.eye(3), t), pose_error(np.eye(3), t, np.eye(3), t)]
    # errors 0, 10; t=20: (0,0)(0,.5)(10,1)(20,1): 7.5 + 10 = 17.5 -> /20 = .875
    assert pose_auc(errs, (20,))["auc@20"] == 0.875
