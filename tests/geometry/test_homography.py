"""Known-answer tests of the homography primitives and the point/line incidence DLT."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _geometry_synth import apply, make_matches, random_homography, random_segments

from lightgluestick.geometry.homography import (
    corner_error,
    hartley_normalization,
    homography_is_degenerate,
    incidence_rows,
    line_cofactor,
    line_endpoint_error,
    line_through_segments,
    line_transfer_error,
    normalize_points,
    point_transfer_error,
    solve_homography_dlt,
    solve_minimal_batched,
    sym_transfer_error,
    warp_lines,
    warp_points,
)

MIXES = [(4, 0), (3, 1), (1, 3), (0, 4)]


def _rel(Ha, Hb):
    Ha = Ha / Ha[2, 2]
    Hb = Hb / Hb[2, 2]
    return np.abs(Ha - Hb).max() / np.abs(Hb).max()


def _exact_pairs(rng, H, n, m):
    p0 = rng.uniform([0, 0], [640, 480], (n, 2))
    l0 = random_segments(rng, m)
    l1 = apply(H, l0)
    # other points of the same infinite line: the constraint is on the line, not the endpoints
    dv = l1[:, 1] - l1[:, 0]
    l1 = np.stack([l1[:, 0] - 0.3 * dv, l1[:, 1] + 0.7 * dv], 1)
    return p0, apply(H, p0), l0, l1


def test_warp_points_numpy_torch_and_batched():
    H = np.array([[2.0, 0.1, 5.0], [0.0, 1.5, -3.0], [0.001, 0.0, 1.0]])
    pts = np.array([[0.0, 0.0], [10.0, 20.0]])
    # hand computation: (x, y) = ((2x + .1y + 5) / w, (1.5y - 3) / w), w = .001x + 1
    expect = np.array([[5.0, -3.0], [(20 + 2 + 5) / 1.01, (30 - 3) / 1.01]])
    np.testing.assert_allclose(warp_points(H, pts), expect, rtol=1e-12)
    out_t = warp_points(torch.from_numpy(H), torch.from_numpy(pts))
    assert isinstance(out_t, torch.Tensor) and out_t.dtype == torch.float64
    np.testing.assert_allclose(out_t.numpy(), expect, rtol=1e-12)
    # batched H [2, 3, 3] with points [2, N, 2]
    Hb = np.stack([H, np.eye(3)])
    out_b = warp_points(Hb, np.stack([pts, pts]))
    np.testing.assert_allclose(out_b[0], expect, rtol=1e-12)
    np.testing.assert_allclose(out_b[1], pts)
    # arbitrary leading dims with one H
    np.testing.assert_allclose(warp_points(H, pts[None, None])[0, 0], expect, rtol=1e-12)
    segs = np.stack([pts, pts[::-1]])  # [2, 2, 2]
    np.testing.assert_allclose(warp_lines(H, segs)[1], expect[::-1], rtol=1e-12)


def test_warp_points_rejects_bad_input():
    with pytest.raises(ValueError):
        warp_points(np.eye(2), np.zeros((3, 2)))
    with pytest.raises(ValueError):
        warp_points(np.eye(3), np.zeros((3, 3)))
    with pytest.raises(TypeError):
        warp_points(np.eye(3), torch.zeros(3, 2))


def test_hartley_normalization_properties():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 500, (50, 2)) + 1000
    pn, T = normalize_points(pts)
    np.testing.assert_allclose(pn.mean(0), 0, atol=1e-12)
    assert math.isclose(np.linalg.norm(pn, axis=1).mean(), math.sqrt(2), rel_tol=1e-12)
    np.testing.assert_allclose(apply(T, pts), pn, atol=1e-12)
    # degenerate: all points equal -> identity scale, no division by zero
    T1 = hartley_normalization(np.ones((5, 2)))
    assert np.isfinite(T1).all() and T1[0, 0] == 1.0


@pytest.mark.parametrize("mix", MIXES, ids=[f"{p}P{n_lines}L" for p, n_lines in MIXES])
def test_minimal_solver_recovers_exact_h(mix):
    rng = np.random.default_rng(10 + mix[0])
    for _ in range(5):
        H = random_homography(rng)
        p0, p1, l0, l1 = _exact_pairs(rng, H, *mix)
        Hest = solve_homography_dlt(p0, p1, l0, l1)
        assert Hest is not None
        assert Hest[2, 2] == 1.0
        assert _rel(Hest, H) < 1e-8


def test_two_points_two_lines_is_not_minimal():
    """2 points + 2 lines leave a 1-parameter family of homographies (only 7 independent rows): the
    system has a 2-D null space for consistent data, the solver reports it, and every member of the
    null space fits the data exactly. One more correspondence of either type fixes H."""
    rng = np.random.default_rng(7)
    from lightgluestick.geometry.homography import pair_normalizations
    for _ in range(5):
        H = random_homography(rng)
        p0, p1, l0, l1 = _exact_pairs(rng, H, 2, 2)
        T0, T1 = pair_normalizations(p0, p1, l0, l1)
        rows = incidence_rows(apply(T0, p0), apply(T1, p1), apply(T0, l0), apply(T1, l1)).reshape(1, 8, 9)
        sv = np.linalg.svd(rows[0], compute_uv=False)
        assert sv[7] < 1e-12 * sv[0] and sv[6] > 1e-4 * sv[0]
        assert not solve_minimal_batched(rows)[1][0]
        assert solve_homography_dlt(p0, p1, l0, l1) is None
        for extra in ((3, 2), (2, 3)):
            q0, q1, m0, m1 = _exact_pairs(rng, H, *extra)
            assert _rel(solve_homography_dlt(q0, q1, m0, m1), H) < 1e-8


def test_batched_minimal_solver_all_mixes_at_once():
    rng = np.random.default_rng(3)
    H = random_homography(rng)
    p0, p1, l0, l1 = _exact_pairs(rng, H, 40, 40)
    from lightgluestick.geometry.homography import denormalize, pair_normalizations
    T0, T1 = pair_normalizations(p0, p1, l0, l1)
    rows = incidence_rows(apply(T0, p0), apply(T1, p1), apply(T0, l0), apply(T1, l1))  # [80, 2, 9]
    samples = []
    for p, n_lines in MIXES:
        for _ in range(20):
            samples.append(np.concatenate([rng.choice(40, p, replace=False), 40 + rng.choice(40, n_lines, replace=False)]))
    A = rows[np.array(samples)].reshape(-1, 8, 9)
    Hn, ok = solve_minimal_batched(A)
    assert ok.all()
    Hs = denormalize(Hn, T0, T1)
    assert max(_rel(h, H) for h in Hs) < 1e-8


def test_overdetermined_dlt_and_hartley_invariance():
    """The normalised DLT is similarity-covariant: transforming both images by similarities S0, S1
    gives exactly S1 H S0^-1 even on noisy data (the unnormalised one does not)."""
    rng = np.random.default_rng(5)
    H = random_homography(rng)
    p0, p1, l0, l1, _, _ = make_matches(rng, H, 30, 20, outlier_ratio=0.0, noise=1.0)
    Ha = solve_homography_dlt(p0, p1, l0, l1)
    assert corner_error(Ha, H, (640, 480)) < 2.0

    def sim(scale, angle, tx, ty):
        c, s = math.cos(angle), math.sin(angle)
        return np.array([[scale * c, -scale * s, tx], [scale * s, scale * c, ty], [0, 0, 1.0]])

    S0, S1 = sim(3.0, 0.4, 1000.0, -200.0), sim(0.05, -1.1, 7.0, 3.0)
    Hb = solve_homography_dlt(apply(S0, p0), apply(S1, p1), apply(S0, l0), apply(S1, l1))
    expect = S1 @ Ha @ np.linalg.inv(S0)
    assert _rel(Hb, expect) < 1e-8
    # without normalisation the covariance does not hold (sanity check that the test can fail)
    Hu = solve_homography_dlt(apply(S0, p0), apply(S1, p1), apply(S0, l0), apply(S1, l1), normalize=False)
    assert _rel(Hu, expect) > 1e-6


def test_dlt_degenerate_and_torch():
    pts = np.stack([np.linspace(0, 100, 6), 2 * np.linspace(0, 100, 6) + 1], 1)  # collinear
    assert solve_homography_dlt(pts, pts * 2) is None
    with pytest.raises(ValueError):
        solve_homography_dlt(pts[:3], pts[:3])
    rng = np.random.default_rng(1)
    H = random_homography(rng)
    p0 = rng.uniform(0, 400, (6, 2))
    out = solve_homography_dlt(torch.from_numpy(p0), torch.from_numpy(apply(H, p0)))
    assert isinstance(out, torch.Tensor) and _rel(out.numpy(), H) < 1e-8
    assert homography_is_degenerate(np.diag([1.0, 1.0, 0.0]))
    assert homography_is_degenerate(np.full((3, 3), np.nan))
    assert not homography_is_degenerate(np.eye(3))


def test_residuals_hand_computed():
    H = np.eye(3)
    H[0, 2] = 3.0  # shift x by 3
    # point: forward error of (0,0)->(3,4) under the shift is 4
    assert point_transfer_error(H, np.array([[0.0, 0.0]]), np.array([[3.0, 4.0]]))[0] == pytest.approx(4.0)
    # line: segment 0 from (0,0) to (10,0) maps to (3,0)-(13,0); segment 1 on the line y = 1, 2 and x
    # extent irrelevant -> distances 1 and 1? use a tilted line y = 1 + x/10 through (0,1) and (10,2)
    l0 = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    l1 = np.array([[[0.0, 1.0], [10.0, 2.0]]])
    # distances of (3,0) and (13,0) to x - 10y + 10 = 0: |3 + 10|/sqrt(101), |13 + 10|/sqrt(101)
    expect = (13 + 23) / math.sqrt(101)
    assert line_transfer_error(H, l0, l1)[0] == pytest.approx(expect, rel=1e-12)
    # batched H
    r = line_transfer_error(np.stack([H, H]), l0, l1)
    assert r.shape == (2, 1) and r[1, 0] == pytest.approx(expect, rel=1e-12)
    # symmetric: forward 4, backward 4 -> 4
    assert sym_transfer_error(H, np.array([[0.0, 0.0]]), np.array([[3.0, 4.0]]))[0] == pytest.approx(4.0)


def test_corner_error_known_value_and_failure():
    Hgt = np.eye(3)
    Hest = np.eye(3)
    Hest[0, 2] = 2.0
    Hest[1, 2] = -1.0
    # every corner moves by sqrt(5)
    assert corner_error(Hest, Hgt, (640, 480)) == pytest.approx(math.sqrt(5))
    # scaling about the origin by 1.01 moves corners by 0, 6.4, |(6.4, 4.8)| = 8, 4.8
    S = np.diag([1.01, 1.01, 1.0])
    assert corner_error(S, Hgt, (640, 480)) == pytest.approx((0 + 6.4 + 8.0 + 4.8) / 4)
    assert corner_error(None, Hgt, (640, 480)) == math.inf
    assert corner_error(torch.eye(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64), (10, 10)) == 0.0


def test_line_cofactor_maps_lines_and_survives_singular_h():
    rng = np.random.default_rng(5)
    H = random_homography(rng)
    C = line_cofactor(H)
    np.testing.assert_allclose(C, np.linalg.det(H) * np.linalg.inv(H).T, rtol=1e-10, atol=1e-12)
    # points on a line of image 0 map onto cof(H) l0
    seg0 = random_segments(rng, 5)
    l1 = line_through_segments(seg0) @ C.T
    x = np.concatenate([apply(H, seg0[:, 0] * 0.3 + seg0[:, 1] * 0.7), np.ones((5, 1))], 1)
    np.testing.assert_allclose((x * l1).sum(1) / np.hypot(l1[:, 0], l1[:, 1]), 0.0, atol=1e-9)
    # batched, and finite for a rank-2 H (no inverse involved)
    assert line_cofactor(np.stack([H, H])).shape == (2, 3, 3)
    S = np.diag([1.0, 2.0, 0.0])
    assert np.isfinite(line_cofactor(S)).all() and np.abs(line_cofactor(S)).max() > 0


def test_line_endpoint_error_known_offsets_and_sliding_invariance():
    rng = np.random.default_rng(6)
    H = random_homography(rng)
    seg0 = random_segments(rng, 20)
    # image-1 endpoints: mapped points of the image-0 line at arbitrary positions (inside or beyond the
    # segment: sliding), moved by known signed offsets along the unit normal of the mapped line
    t = rng.uniform(-0.8, 1.8, (20, 2))
    on = apply(H, seg0[:, :1] + t[..., None] * (seg0[:, 1:] - seg0[:, :1]))  # [20, 2, 2]
    L = line_through_segments(seg0) @ line_cofactor(H).T
    nrm = L[:, :2] / np.hypot(L[:, 0], L[:, 1])[:, None]
    off = rng.uniform(-3, 3, (20, 2))
    seg1 = on + off[..., None] * nrm[:, None, :]
    d = line_endpoint_error(H, seg0, seg1)
    assert d.shape == (20, 2)
    np.testing.assert_allclose(np.abs(d), np.abs(off), atol=1e-8)
    np.testing.assert_array_equal(np.sign(d[:, 0] * d[:, 1]), np.sign(off[:, 0] * off[:, 1]))
    # sliding the image-1 endpoints along the mapped line does not change the residual
    seg1b = seg1 + rng.uniform(-40, 40, (20, 2, 1)) * np.stack([-nrm[:, 1], nrm[:, 0]], 1)[:, None, :]
    np.testing.assert_allclose(line_endpoint_error(H, seg0, seg1b), d, atol=1e-8)
    # the other direction (mapped image-0 endpoints to the line through two image-1 endpoints) does
    # change: it measures against a line fitted to two perturbed endpoints
    assert np.abs(line_transfer_error(H, seg0, seg1b) - line_transfer_error(H, seg0, seg1)).max() > 0.1
    # hand-computed: shift x by 3; image-0 line y = 0 maps to y = 0; endpoints (50, 1) and (-7, -2)
    Hs = np.eye(3)
    Hs[0, 2] = 3.0
    d = line_endpoint_error(Hs, np.array([[[0.0, 0.0], [10.0, 0.0]]]), np.array([[[50.0, 1.0], [-7.0, -2.0]]]))
    np.testing.assert_allclose(np.abs(d), [[1.0, 2.0]])
    assert d[0, 0] * d[0, 1] < 0
    # batched H, zero-length image-0 segment -> nan, bad shapes
    assert line_endpoint_error(np.stack([H, Hs]), seg0, seg1).shape == (2, 20, 2)
    z = seg0.copy()
    z[0, 1] = z[0, 0]
    assert np.isnan(line_endpoint_error(H, z, seg1)[0]).all() and np.isfinite(line_endpoint_error(H, z, seg1)[1:]).all()
    with pytest.raises(ValueError, match=r"\[M, 2, 2\]"):
        line_endpoint_error(H, seg0, seg1[:3])
    with pytest.raises(ValueError, match="3, 3"):
        line_endpoint_error(np.eye(2), seg0, seg1)
