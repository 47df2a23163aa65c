"""What ``info["success"]`` means: the success rule of :func:`estimate_homography` (inlier floor, chance
support, search length, conditioning, horizon, orientation), its ``reason`` strings, and the
``solver="opencv"`` path that shares it. Synthetic cases with known H and fixed seeds."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
from _geometry_synth import HH, W, apply, make_matches, random_homography

from lightgluestick.geometry import corner_error, estimate_homography
from lightgluestick.geometry.problem import HomographyProblem
from lightgluestick.geometry.success import found_confidence, verify

SIZE = (W, HH)


def _noise_pairs(seed, n=200, box=(W, HH)):
    rng = np.random.default_rng(seed)
    return rng.uniform([0, 0], box, (n, 2)), rng.uniform([0, 0], box, (n, 2))


def _assert_failure(H, info):
    assert H is None and info["success"] is False and info["reason"]
    assert not info["point_inliers"].any() and not info["line_inliers"].any()
    assert info["score"] == math.inf


@pytest.mark.parametrize("solver", ["hybrid", "opencv"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pure_noise_is_a_failure(seed, solver):
    """200 random pairs: the best model fits its minimal sample and about one more by chance."""
    p0, p1 = _noise_pairs(seed)
    H, info = estimate_homography(p0, p1, seed=seed, solver=solver)
    _assert_failure(H, info)
    m = re.search(r"too few inliers \((\d+) < (\d+)\)", info["reason"])
    assert m and int(m.group(1)) < 8 <= int(m.group(2)) == info["required_inliers"], info["reason"]
    if solver == "hybrid":
        assert info["converged"] is False and info["iterations"] == 10000
        assert info["reason"].startswith("max iterations (10000) reached without a model reaching the confidence")


def test_pure_noise_lines_and_mixed_fail():
    rng = np.random.default_rng(7)
    H = random_homography(rng)
    p0, p1, l0, l1, _, _ = make_matches(rng, H, 100, 100, outlier_ratio=1.0)
    for args in ((None, None, l0, l1), (p0, p1, l0, l1)):
        _assert_failure(*estimate_homography(*args, seed=0, max_iters=3000))


@pytest.mark.parametrize("solver", ["hybrid", "opencv"])
@pytest.mark.parametrize("seed", [0, 1, 4, 7])
def test_95_percent_outliers_found_or_reported(seed, solver):
    """100 true inliers among 2000 (an all-inlier sample has probability 6e-6): either the model is
    right or it is a failure with a reason, never a wrong H as success. With seed 0, scene 1 holds a wrong
    model supported by 11 inliers (9 true + 2 outliers) that must not come back as a success; scenes 4 and
    7 are ones OpenCV's solver finds."""
    rng = np.random.default_rng(seed)
    Hgt = random_homography(rng)
    p0, p1, _, _, pin, _ = make_matches(rng, Hgt, 2000, 0, outlier_ratio=0.95, noise=0.5)
    for s in {0, seed}:
        H, info = estimate_homography(p0, p1, seed=s, solver=solver)
        if info["success"]:
            assert corner_error(H, Hgt, SIZE) < 1.0
            assert (info["point_inliers"] & pin).sum() >= 90 and (info["point_inliers"] & ~pin).sum() <= 5
        else:
            _assert_failure(H, info)


def test_lucky_find_in_a_short_search_is_a_failure():
    """Rule 4 on the scene above (seed 0): the best model's 11 inliers among 2000 could not have been
    sampled by 10 000 hypotheses (probability ~5e-6) - a lucky find of LO, wrong by 174 px."""
    rng = np.random.default_rng(1)
    Hgt = random_homography(rng)
    p0, p1, _, _, _, _ = make_matches(rng, Hgt, 2000, 0, outlier_ratio=0.95, noise=0.5)
    H, info = estimate_homography(p0, p1, seed=0)
    _assert_failure(H, info)
    assert "too small for the 10000 hypotheses drawn to have sampled it" in info["reason"]
    assert "raise max_iters" in info["reason"] and info["converged"] is False


def test_found_confidence_known_values():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 500, (2000, 2))
    prob = HomographyProblem(p, p, np.zeros((0, 2, 2)), np.zeros((0, 2, 2)), 2.0)
    inl = np.zeros(2000, bool)
    none = np.zeros(0, bool)
    for k, n_hyp in ((11, 10000), (100, 10000), (100, 1000), (1000, 50)):
        inl[:] = False
        inl[:k] = True
        P = np.prod([(k - j) / (2000 - j) for j in range(4)])
        expect = 1 - (1 - P) ** n_hyp
        got = found_confidence(prob, inl, none, np.array([n_hyp, 0, 0, 0]))
        assert got == pytest.approx(expect, rel=1e-9)
    assert found_confidence(prob, inl, none, np.array([0, 0, 0, 0])) == 0.0


def test_dense_noise_needs_more_than_the_floor():
    """2000 random pairs inside a 64 x 48 px box: an arbitrary H fits ~8 of them by chance within 2 px,
    so the best of 10 000 models clears the floor of 8 inliers; the chance criterion asks for more."""
    p0, p1 = _noise_pairs(3, n=2000, box=(64, 48))
    H, info = estimate_homography(p0, p1, seed=0)
    _assert_failure(H, info)
    m = re.search(r"too few inliers \((\d+) < (\d+)\)", info["reason"])
    assert m, info["reason"]
    n, required = int(m.group(1)), int(m.group(2))
    assert n >= 8 and required > n and required == info["required_inliers"]
    assert "rule out chance support" in info["reason"]


def test_clean_scene_succeeds_and_converges():
    rng = np.random.default_rng(2024)
    Hgt = random_homography(rng)
    p0, p1, l0, l1, _, _ = make_matches(rng, Hgt, 300, 300, outlier_ratio=0.5, noise=0.5)
    H, info = estimate_homography(p0, p1, l0, l1, seed=0)
    assert info["success"] and info["reason"] == "" and info["converged"] is True
    assert info["iterations"] < 10000 and 8 <= info["required_inliers"] <= 12
    assert corner_error(H, Hgt, SIZE) < 0.5


def _mirror_scene(seed=0):
    rng = np.random.default_rng(seed)
    M = np.array([[-1.0, 0.0, W], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # left-right mirror of image 1
    Hgt = M @ random_homography(rng)
    p0, p1, l0, l1, _, _ = make_matches(rng, Hgt, 200, 60, outlier_ratio=0.3, noise=0.5)
    return Hgt, p0, p1, l0, l1


def test_reflection_is_refused_unless_allowed():
    Hgt, p0, p1, l0, l1 = _mirror_scene()
    for args in ((p0, p1), (p0, p1, l0, l1)):
        H, info = estimate_homography(*args, seed=0)
        _assert_failure(H, info)
        assert "reverses orientation" in info["reason"] and "allow_reflection=True" in info["reason"]
        H, info = estimate_homography(*args, seed=0, allow_reflection=True)
        assert info["success"] and corner_error(H, Hgt, SIZE) < 0.5


def test_opencv_cannot_find_a_mirror_and_says_so():
    """USAC's sample check rejects orientation-reversing samples: on a mirrored scene cv2 returns a
    model of 5 chance inliers (corner error ~350 px); through estimate_homography that is a failure."""
    import cv2

    Hgt, p0, p1, _, _ = _mirror_scene()
    Hcv, mask = cv2.findHomography(p0, p1, cv2.USAC_MAGSAC, 2.0)
    assert Hcv is None or corner_error(Hcv, Hgt, SIZE) > 50  # what the wrapper protects from
    for allow in (False, True):
        H, info = estimate_homography(p0, p1, seed=0, solver="opencv", allow_reflection=allow)
        _assert_failure(H, info)
        assert "too few inliers" in info["reason"]


def test_horizon_through_the_inliers_is_refused():
    """Exact matches of an H whose horizon (w = 0) is the vertical line x = 320 of image 0: the points
    right of it are mapped 'through infinity'. No pair of cameras sees a plane like that."""
    rng = np.random.default_rng(0)
    Hgt = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0 / 320.0, 0.0, 1.0]])
    p0 = rng.uniform([0, 0], [W, HH], (400, 2))
    w = 1.0 - p0[:, 0] / 320.0
    p0 = p0[np.abs(w) > 0.2]
    p1 = apply(Hgt, p0)
    assert (p0[:, 0] > 320).sum() > 50  # both sides of the horizon are present
    H, info = estimate_homography(p0, p1, seed=0)
    _assert_failure(H, info)
    assert "horizon" in info["reason"]
    # the same H on the points of one side is fine
    one = p0[:, 0] < 320
    H, info = estimate_homography(p0[one], p1[one], seed=0)
    assert info["success"] and np.abs(H - Hgt).max() < 1e-6


def test_near_singular_h_is_refused():
    """Rule 5 on its own (white box): well-spread inliers, but the H handed to the check is nearly
    rank 1 over them."""
    rng = np.random.default_rng(1)
    Hgt = random_homography(rng)
    p0 = rng.uniform([0, 0], [W, HH], (100, 2))
    p1 = apply(Hgt, p0)
    prob = HomographyProblem(p0, p1, np.zeros((0, 2, 2)), np.zeros((0, 2, 2)), 2.0)
    inl, none = np.ones(100, bool), np.zeros(0, bool)
    counts = np.array([500, 0, 0, 0])
    good = prob.T1 @ Hgt @ np.linalg.inv(prob.T0)
    assert verify(prob, good, inl, none, counts, 8, 1.0, False, searched_out=False)[0] == ""
    U, S, Vt = np.linalg.svd(good)
    bad = U @ np.diag([S[0], 1e-5 * S[0], 1e-5 * S[0]]) @ Vt
    reason, required = verify(prob, bad, inl, none, counts, 8, 1.0, False, searched_out=False)
    assert reason.startswith("near-singular homography") and required == 8


def test_min_inliers_floor():
    rng = np.random.default_rng(5)
    Hgt = random_homography(rng)
    p0, p1, _, _, _, _ = make_matches(rng, Hgt, 10, 0, outlier_ratio=0.0, noise=0.3)
    H, info = estimate_homography(p0, p1, seed=0)
    assert info["success"] and info["required_inliers"] == 8
    H, info = estimate_homography(p0, p1, seed=0, min_inliers=12)
    _assert_failure(H, info)
    assert "too few inliers (10 < 12)" in info["reason"] and info["required_inliers"] == 12


def test_opencv_solver_result_layout_and_determinism():
    rng = np.random.default_rng(2024)
    Hgt = random_homography(rng)
    p0, p1, _, _, pin, _ = make_matches(rng, Hgt, 300, 0, outlier_ratio=0.5, noise=0.5)
    copies = (p0.copy(), p1.copy())
    H, info = estimate_homography(p0, p1, seed=3, solver="opencv")
    assert info["success"] and info["reason"] == "" and info["solver"] == "opencv"
    assert info["converged"] is None and info["iterations"] == 0 and info["lo_runs"] == 0
    assert H.shape == (3, 3) and H[2, 2] == pytest.approx(1.0) and corner_error(H, Hgt, SIZE) < 0.5
    m = info["point_inliers"]
    assert m.dtype == bool and m.shape == (300,) and info["num_point_inliers"] == int(m.sum())
    assert (m & pin).sum() >= 0.95 * pin.sum() and (m & ~pin).sum() <= 3
    assert info["line_inliers"].shape == (0,) and math.isfinite(info["score"])
    H2, info2 = estimate_homography(p0, p1, seed=3, solver="opencv")
    np.testing.assert_array_equal(H, H2)
    np.testing.assert_array_equal(m, info2["point_inliers"])
    for a, c in zip((p0, p1), copies, strict=True):
        np.testing.assert_array_equal(a, c)
    # torch in, torch out
    Ht, infot = estimate_homography(torch.from_numpy(p0).float(), torch.from_numpy(p1).float(), seed=3,
                                    solver="opencv")
    assert isinstance(Ht, torch.Tensor) and Ht.dtype == torch.float32 and infot["point_inliers"].dtype == torch.bool
    # fewer than 4 points: a defined failure
    H, info = estimate_homography(p0[:3], p1[:3], solver="opencv")
    _assert_failure(H, info)


def test_solver_and_rule_parameters_are_validated():
    rng = np.random.default_rng(0)
    Hgt = random_homography(rng)
    p0, p1, l0, l1, _, _ = make_matches(rng, Hgt, 20, 20)
    with pytest.raises(ValueError, match="solver='opencv' takes points only"):
        estimate_homography(p0, p1, l0, l1, solver="opencv")
    with pytest.raises(ValueError, match="solver must be one of"):
        estimate_homography(p0, p1, solver="poselib")
    with pytest.raises(TypeError, match="int seed"):
        estimate_homography(p0, p1, solver="opencv", seed=np.random.default_rng(0))
    for bad in (3, 2.5, True):
        with pytest.raises(ValueError, match="min_inliers"):
            estimate_homography(p0, p1, min_inliers=bad)
    with pytest.raises(TypeError, match="allow_reflection"):
        estimate_homography(p0, p1, allow_reflection="yes")
    with pytest.raises(ValueError, match="degeneracy_px"):
        estimate_homography(p0, p1, degeneracy_px=-1.0)


def test_real_extreme_homographies_pass_the_rule(data_dir):
    """The conditioning / horizon / orientation checks must not refuse real views: for every ground-truth
    H of the Extreme View Dataset and Oxford-affine, matches over the overlap of the two images (0.5 px
    noise, 30 % outliers) give a success that agrees with the ground truth over the overlap."""
    import cv2

    from lightgluestick_lab.eval import datasets as ds

    pairs = []
    for name, load in (("evd", ds.evd), ("oxford_affine", ds.oxford_affine)):
        if not (data_dir / name).is_dir():
            pytest.skip(f"shared data not found: {data_dir / name}")
        pairs += load(data_dir / name)
    rng = np.random.default_rng(0)
    for pair in pairs:
        h0, w0 = cv2.imread(str(pair.image0_path), cv2.IMREAD_GRAYSCALE).shape
        h1, w1 = cv2.imread(str(pair.image1_path), cv2.IMREAD_GRAYSCALE).shape
        Hgt = pair.H_0to1
        x0 = rng.uniform([0, 0], [w0, h0], (4000, 2))
        q = np.concatenate([x0, np.ones((4000, 1))], 1) @ Hgt.T
        x1 = q[:, :2] / q[:, 2:]
        in_front = q[:, 2] * np.sign(np.median(q[:, 2])) > 0  # H is defined up to sign (EVD's vin is negative)
        inside = in_front & (x1 >= 0).all(1) & (x1[:, 0] < w1) & (x1[:, 1] < h1)
        x0, x1 = x0[inside][:300], x1[inside][:300] + rng.normal(0, 0.5, (min(300, inside.sum()), 2))
        n_out = int(0.3 * len(x0))
        x1[:n_out] = rng.uniform([0, 0], [w1, h1], (n_out, 2))
        H, info = estimate_homography(x0, x1, threshold=2.0, seed=0)
        assert info["success"], (pair.name, info["reason"])
        # accurate where the data are (image corners can lie far outside a small overlap)
        assert np.abs(apply(H, x0[n_out:]) - apply(Hgt, x0[n_out:])).max() < 1.0, pair.name
