"""Known-answer tests of the hybrid point + line RANSAC."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _geometry_synth import apply, make_matches, random_homography

from lightgluestick.geometry import corner_error, estimate_homography
from lightgluestick.geometry.ransac import SOLVER_NAMES

SIZE = (640, 480)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(2024)
    H = random_homography(rng)
    p0, p1, l0, l1, pin, lin = make_matches(rng, H, 300, 300, outlier_ratio=0.5, noise=0.5)
    return H, p0, p1, l0, l1, pin, lin


def _check_masks(info, pin, lin):
    if pin is not None:
        assert info["point_inliers"].dtype == bool and info["point_inliers"].shape == pin.shape
        # nearly all true inliers found, (almost) no outlier accepted: random outliers rarely fall within 2 px
        assert (info["point_inliers"] & pin).sum() >= 0.95 * pin.sum()
        assert (info["point_inliers"] & ~pin).sum() <= 0.02 * (~pin).sum()
    if lin is not None:
        assert info["line_inliers"].shape == lin.shape
        assert (info["line_inliers"] & lin).sum() >= 0.9 * lin.sum()
        assert (info["line_inliers"] & ~lin).sum() <= 0.05 * (~lin).sum()


@pytest.mark.parametrize("mode", ["points", "lines", "mixed"])
def test_recovers_h_with_half_outliers(scene, mode):
    H, p0, p1, l0, l1, pin, lin = scene
    if mode == "points":
        args, masks = (p0, p1, None, None), (pin, None)
    elif mode == "lines":
        args, masks = (None, None, l0, l1), (None, lin)
    else:
        args, masks = (p0, p1, l0, l1), (pin, lin)
    Hest, info = estimate_homography(*args, threshold=2.0, seed=0)
    assert info["success"] and info["reason"] == ""
    assert Hest.shape == (3, 3) and Hest[2, 2] == pytest.approx(1.0)
    assert corner_error(Hest, H, SIZE) < 0.5
    _check_masks(info, *masks)
    assert sum(info["solver_counts"].values()) == info["iterations"] > 0
    used = {k for k, v in info["solver_counts"].items() if v}
    if mode == "points":
        assert used == {"4P"}
    elif mode == "lines":
        assert used == {"4L"}
    else:
        assert len(used) >= 3  # adaptive choice actually mixes solvers
    assert math.isfinite(info["score"]) and info["score"] >= 0
    assert info["num_point_inliers"] == int(info["point_inliers"].sum())


def test_mixed_beats_each_type_when_both_are_scarce():
    """Points only in the top-left quarter and few lines: neither type alone pins the whole image down
    well, together they do (the hybrid solvers and the joint LO / refinement use both)."""
    errs = {"p": [], "l": [], "pl": []}
    for s in range(6):
        rng = np.random.default_rng(s)
        H = random_homography(rng)
        _, _, l0, l1, _, _ = make_matches(rng, H, 0, 20, outlier_ratio=0.5, noise=0.5)
        p0 = rng.uniform([0, 0], [320, 240], (40, 2))
        p1 = apply(H, p0) + rng.normal(0, 0.5, (40, 2))
        p1[:20] = rng.uniform([0, 0], [640, 480], (20, 2))
        for name, args in (("p", (p0, p1)), ("l", (None, None, l0, l1)), ("pl", (p0, p1, l0, l1))):
            Hest, info = estimate_homography(*args, seed=1)
            errs[name].append(corner_error(Hest, H, SIZE))
    med = {k: float(np.median(v)) for k, v in errs.items()}
    assert max(errs["pl"]) < 3.0, errs
    assert med["pl"] < 0.7 * min(med["p"], med["l"]), med


def test_deterministic_with_seed_and_inputs_untouched(scene):
    H, p0, p1, l0, l1, _, _ = scene
    copies = [a.copy() for a in (p0, p1, l0, l1)]
    Ha, ia = estimate_homography(p0, p1, l0, l1, seed=123)
    Hb, ib = estimate_homography(p0, p1, l0, l1, seed=123)
    np.testing.assert_array_equal(Ha, Hb)
    np.testing.assert_array_equal(ia["point_inliers"], ib["point_inliers"])
    np.testing.assert_array_equal(ia["line_inliers"], ib["line_inliers"])
    assert ia["iterations"] == ib["iterations"] and ia["solver_counts"] == ib["solver_counts"]
    for a, c in zip((p0, p1, l0, l1), copies, strict=True):
        np.testing.assert_array_equal(a, c)


def test_torch_inputs_give_torch_outputs(scene):
    H, p0, p1, l0, l1, pin, lin = scene
    t = [torch.from_numpy(a).float() for a in (p0, p1, l0, l1)]
    before = [x.clone() for x in t]
    Hest, info = estimate_homography(*t, seed=0)
    assert isinstance(Hest, torch.Tensor) and Hest.dtype == torch.float32
    assert info["point_inliers"].dtype == torch.bool and info["line_inliers"].shape == (300,)
    assert corner_error(Hest.double(), torch.from_numpy(H), SIZE) < 0.5
    for a, b in zip(t, before, strict=True):
        assert torch.equal(a, b)


def test_collinear_points_fail_or_are_correct():
    rng = np.random.default_rng(0)
    H = random_homography(rng)
    x = rng.uniform(0, 600, 200)
    p0 = np.stack([x, 0.5 * x + 20], 1)
    for noise in (0.0, 0.5):
        p1 = apply(H, p0) + rng.normal(0, noise, p0.shape)
        Hest, info = estimate_homography(p0, p1, seed=0, max_iters=2000)
        if info["success"]:
            assert corner_error(Hest, H, SIZE) < 2.0
        else:
            assert Hest is None and info["reason"]
            assert not info["point_inliers"].any()
    # collinear points + a few good lines: the lines make it well posed (mixed solvers)
    p0c, p1c, l0, l1, _, _ = make_matches(rng, H, 10, 12, outlier_ratio=0.0, noise=0.2)
    Hest, info = estimate_homography(p0, apply(H, p0), l0, l1, seed=0)
    assert info["success"] and corner_error(Hest, H, SIZE) < 1.0


@pytest.mark.parametrize("layout", ["one_line", "star"])
def test_degenerate_line_layouts_fail(layout):
    """All segments on one infinite line, or all through one point (dual of collinear points): no
    homography is determined, so the estimator must fail rather than return an arbitrary H."""
    rng = np.random.default_rng(0)
    H = random_homography(rng)
    if layout == "one_line":
        t = np.sort(rng.uniform(0, 600, (40, 2)), 1)
        l0 = np.stack([np.stack([t[:, 0], 0.3 * t[:, 0] + 50], 1), np.stack([t[:, 1], 0.3 * t[:, 1] + 50], 1)], 1)
    else:
        ang = rng.uniform(0, np.pi, 40)
        d = np.stack([np.cos(ang), np.sin(ang)], 1)
        r = rng.uniform(20, 200, (40, 2))
        l0 = np.stack([[300, 200] + d * r[:, :1], [300, 200] - d * r[:, 1:]], 1)
    for noise in (0.0, 0.5):
        l1 = apply(H, l0) + rng.normal(0, noise, l0.shape)
        Hest, info = estimate_homography(None, None, l0, l1, seed=0, max_iters=1000)
        assert Hest is None and not info["success"] and not info["line_inliers"].any()


def test_too_few_or_infeasible_is_a_defined_failure():
    rng = np.random.default_rng(1)
    H = random_homography(rng)
    p0, p1, l0, l1, _, _ = make_matches(rng, H, 3, 3, outlier_ratio=0.0)
    for args in ((p0, p1), (p0[:2], p1[:2], l0[:1], l1[:1]), (None, None, l0, l1),
                 (np.zeros((0, 2)), np.zeros((0, 2)))):
        Hest, info = estimate_homography(*args, seed=0)
        assert Hest is None and info["success"] is False and info["reason"]
        assert info["score"] == math.inf
    # 2 points + 2 lines is 4 correspondences but no minimal solver exists for it
    Hest, info = estimate_homography(p0[:2], p1[:2], l0[:2], l1[:2], seed=0)
    assert Hest is None and not info["success"] and "solver" in info["reason"]
    # zero-length segments are never usable
    z = np.repeat(p0[:1, None], 2, 1).repeat(4, 0)
    Hest, info = estimate_homography(None, None, z, z, seed=0)
    assert Hest is None and not info["success"]
    # exactly 4 points or 3 points + 1 line: any 4 correspondences fit some H exactly, so by default
    # nothing verifies it (a failure); min_inliers=4 accepts the exact solution
    q0, q1, m0, m1, _, _ = make_matches(rng, H, 4, 1, outlier_ratio=0.0, noise=0.0, slide=0.0)
    for args in ((q0, q1), (q0[:3], q1[:3], m0, m1)):
        Hest, info = estimate_homography(*args, seed=0)
        assert Hest is None and not info["success"] and "too few inliers (4 < 8)" in info["reason"]
        Hest, info = estimate_homography(*args, seed=0, min_inliers=4)
        assert info["success"] and corner_error(Hest, H, SIZE) < 1e-6


def test_input_validation():
    p = np.zeros((10, 2))
    with pytest.raises(ValueError, match="points0 and points1"):
        estimate_homography(p, None)
    with pytest.raises(ValueError, match="differ in length"):
        estimate_homography(p, p[:9])
    with pytest.raises(ValueError, match=r"\[N, 2\]"):
        estimate_homography(np.zeros((10, 3)), np.zeros((10, 3)))
    with pytest.raises(ValueError, match=r"\[M, 2, 2\]"):
        estimate_homography(None, None, np.zeros((5, 2)), np.zeros((5, 2)))
    bad = p.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        estimate_homography(bad, p)
    for kw in ({"threshold": 0}, {"threshold": float("nan")}, {"confidence": 1.0}, {"max_iters": 0},
               {"solvers": ("5P",)}, {"solvers": ("2P2L",)}):
        with pytest.raises(ValueError):
            estimate_homography(p, p, **kw)
    with pytest.raises(TypeError):
        estimate_homography(object(), object())
    assert SOLVER_NAMES == ("4P", "3P1L", "1P3L", "4L")


def test_solver_subset_and_iteration_bounds(scene):
    H, p0, p1, l0, l1, _, _ = scene
    Hest, info = estimate_homography(p0, p1, l0, l1, seed=0, solvers=("3P1L", "1P3L"), max_iters=300)
    assert info["success"] and corner_error(Hest, H, SIZE) < 0.5
    assert info["solver_counts"]["4P"] == info["solver_counts"]["4L"] == 0
    assert info["iterations"] <= 300
    # without refinement and LO the answer is still good, the refined flag stays False
    Hest, info = estimate_homography(p0, p1, seed=0, refine=False, lo_iters=0)
    assert info["success"] and not info["refined"] and info["lo_runs"] == 0
    assert corner_error(Hest, H, SIZE) < 2.0


@pytest.mark.parametrize("n", [40, 2000])  # key-based (small) and rejection (large) samplers
def test_sampler_distinct_and_proportional(n):
    from lightgluestick.geometry.search import sample_indices

    rng = np.random.default_rng(0)
    idx = sample_indices(rng, n, 4, 3000)
    srt = np.sort(idx, 1)
    assert idx.shape == (3000, 4) and (srt[:, 1:] != srt[:, :-1]).all() and idx.min() >= 0 and idx.max() < n
    # single draws follow the weights exactly in expectation: check the heavy half gets its share
    w = np.where(np.arange(n) < n // 2, 3.0, 1.0)
    w /= w.sum()
    one = sample_indices(rng, n, 1, 20000, w)[:, 0]
    assert abs((one < n // 2).mean() - 0.75) < 0.02
    four = sample_indices(rng, n, 4, 2000, w)
    srt = np.sort(four, 1)
    assert (srt[:, 1:] != srt[:, :-1]).all()
    assert (four < n // 2).mean() > 0.65


def test_many_lines_only():
    rng = np.random.default_rng(11)
    H = random_homography(rng)
    _, _, l0, l1, _, lin = make_matches(rng, H, 0, 1200, outlier_ratio=0.6, noise=0.5)
    Hest, info = estimate_homography(None, None, l0, l1, seed=0)
    assert info["success"] and corner_error(Hest, H, SIZE) < 0.5
    _check_masks(info, None, lin)


def test_ml_jacobian_matches_finite_differences():
    from lightgluestick.geometry.problem import ml_jacobian, ml_residuals

    rng = np.random.default_rng(3)
    H = random_homography(rng)
    H = H / np.linalg.norm(H)
    p0, p1, l0, l1, _, _ = make_matches(rng, H, 7, 5, outlier_ratio=0.3, noise=2.0)
    p0, p1, l0, l1 = p0 / 300, p1 / 300, l0 / 300, l1 / 300  # O(1) coordinates like the normalised ones
    x0 = np.concatenate([p0, np.ones((7, 1))], 1)
    a = np.concatenate([l0[:, 0], np.ones((5, 1))], 1)
    b = np.concatenate([l0[:, 1], np.ones((5, 1))], 1)
    L0 = np.cross(a, b)
    E1 = np.concatenate([l1, np.ones((5, 2, 1))], 2)
    J = ml_jacobian(H, x0, L0, E1)
    assert J.shape == (2 * 7 + 2 * 5, 9)
    num = np.zeros_like(J)
    for k in range(9):
        dH = np.zeros(9)
        dH[k] = 1e-7
        num[:, k] = (ml_residuals(H + dH.reshape(3, 3), x0, p1, L0, E1)
                     - ml_residuals(H - dH.reshape(3, 3), x0, p1, L0, E1)) / 2e-7
    np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-6 * np.abs(num).max())


@pytest.mark.parametrize("n_points, case", [(0, "slide"), (12, "slide"), (0, "partial"), (12, "partial"),
                                           (0, "noisy image 0")])
def test_lines_reach_the_least_squares_bound(n_points, case):
    """The report's case: 60 segments (and 12 points), 50 % outliers, 0.5 px endpoint noise, image-1
    endpoints sliding along the line by up to 20 % ("slide"); "partial": image 1 sees only 25-50 % of
    each segment; "noisy image 0": the same noise on image 0 too. The median corner error must be
    within 1.3x of a least-squares fit of the maximum-likelihood residuals on the *true* inliers
    (independent implementation in the bench), and no success may be far off. A line residual that maps
    the image-0 endpoints against the line through two noisy image-1 endpoints (which extrapolates it)
    fails this bound on "partial"."""
    from lightgluestick_lab.bench.ransac import least_squares_oracle

    kw = {"partial": {"partial": (0.25, 0.5)}, "noisy image 0": {"noise0": 0.5}}.get(case, {})
    ours, bound = [], []
    for s in range(8):
        rng = np.random.default_rng(200 + s)
        H = random_homography(rng)
        p0, p1, l0, l1, pin, lin = make_matches(rng, H, n_points, 60, outlier_ratio=0.5, noise=0.5, **kw)
        args = (p0, p1, l0, l1) if n_points else (None, None, l0, l1)
        Hest, info = estimate_homography(*args, seed=s)
        err = corner_error(Hest, H, SIZE)
        assert info["success"] and err < 3.0, (s, err, info["reason"])
        ours.append(err)
        bound.append(corner_error(least_squares_oracle(H, p0[pin], p1[pin], l0[lin], l1[lin]), H, SIZE))
    assert np.median(ours) <= 1.3 * np.median(bound), (np.median(ours), np.median(bound))
