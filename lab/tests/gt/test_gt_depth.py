"""Ground truth from depth + intrinsics + pose (docs/reference.md §2.3).

The main check is a synthetic plane seen by two cameras: the plane induces a homography, and the
depth GT must give the same labels as the homography GT."""

import math

import numpy as np
import pytest
import torch

from lightgluestick_lab.gt import (
    IGNORE,
    UNMATCHED,
    gt_line_matches_depth,
    gt_line_matches_homography,
    gt_point_matches_depth,
    gt_point_matches_homography,
    sample_depth,
)

D = torch.float64
W, H = 320, 240
F = 300.0


def rot(ax, ay, az):
    ax, ay, az = (math.radians(a) for a in (ax, ay, az))
    Rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    Ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    Rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def plane_scene(tilt=15.0):
    """Camera 0 at the origin looking at the plane n·X = d; camera 1 rotated and translated.
    Returns K, T_0to1 [4, 4], H_0to1, depth0, depth1 (analytic, per pixel centre)."""
    K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])
    n = rot(tilt, -10.0, 0.0) @ np.array([0, 0, 1.0])  # a tilted plane
    d = 8.0
    R = rot(3.0, -6.0, 2.0)
    t = np.array([0.6, -0.2, 0.4])
    T01 = np.eye(4)
    T01[:3, :3], T01[:3, 3] = R, t
    Hm = K @ (R + np.outer(t, n) / d) @ np.linalg.inv(K)
    Hm /= Hm[2, 2]
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1
    depth0 = d / (rays @ n)  # X0 = s r, n·X0 = d
    # camera 1: X0 = R^T (s r - t), n·X0 = d  ->  s = (d + n·R^T t) / (n·R^T r)
    nR = R @ n  # (n·R^T r) = (R n)·r
    depth1 = (d + n @ (R.T @ t)) / (rays @ nR)
    assert depth0.min() > 0 and depth1.min() > 0

    def tt(x):
        return torch.as_tensor(x, dtype=D)

    return tt(K), tt(T01), tt(Hm), tt(depth0), tt(depth1)


def hwarp(p, Hm):
    p = np.asarray(p, dtype=np.float64)
    q = np.concatenate([p, np.ones_like(p[..., :1])], -1) @ np.asarray(Hm).T
    return q[..., :2] / q[..., 2:]


def test_sample_depth_bilinear_nearest_invalid():
    depth = torch.tensor([[[1.0, 2.0, 0.0], [3.0, 4.0, 5.0]]], dtype=D)  # [1, 2, 3], one hole
    pts = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [0.5, 0.5], [0.5, 0.0], [1.4, 0.2], [1.9, 0.3],
                         [-0.4, 0.0], [-0.6, 0.0], [2.0, 0.0]]], dtype=D)
    d, valid = sample_depth(pts, depth)
    # pixel centres exact; (0.5, 0.5) = mean of 1,2,3,4; (0.5, 0) = 1.5;
    # (1.4, 0.2) touches the hole -> nearest pixel (1, 0) = 2; (1.9, 0.3) -> nearest (2, 0) = hole;
    # (-0.4, 0) is within half a pixel of the border -> border value 1; (-0.6, 0) is outside
    assert d[0].tolist() == pytest.approx([1.0, 4.0, 2.5, 1.5, 2.0, 0.0, 1.0, 0.0, 0.0])
    assert valid[0].tolist() == [True, True, True, True, True, False, True, False, False]


def test_points_plane_depth_agrees_with_homography():
    K, T01, Hm, depth0, depth1 = plane_scene()
    g = np.random.default_rng(0)
    n = 300
    kp0 = np.stack([g.uniform(40, W - 40, n), g.uniform(30, H - 30, n)], -1)
    w = hwarp(kp0, Hm)
    keep = (w[:, 0] > 30) & (w[:, 0] < W - 30) & (w[:, 1] > 30) & (w[:, 1] < H - 30)
    kp0, w = kp0[keep], w[keep]
    ang = g.uniform(0, 2 * np.pi, len(w))
    r = g.uniform(0, 8, len(w))
    kp1 = w + np.stack([np.cos(ang), np.sin(ang)], -1) * r[:, None]
    kp1 = np.concatenate([kp1, np.stack([g.uniform(30, W - 30, 80), g.uniform(30, H - 30, 80)], -1)])
    kp1 = kp1[g.permutation(len(kp1))]
    k0, k1 = torch.from_numpy(kp0)[None], torch.from_numpy(kp1)[None]
    oh = gt_point_matches_homography(k0, k1, Hm[None])
    od = gt_point_matches_depth(k0, k1, depth0[None], depth1[None], K, K, T01[None])
    assert torch.equal(oh["matches0"], od["matches0"])
    assert torch.equal(oh["matches1"], od["matches1"])
    assert torch.equal(oh["assignment"], od["assignment"])
    np.testing.assert_allclose(od["proj_0to1"][0].numpy(), w, atol=1e-3)
    m0 = od["matches0"]
    assert (m0 >= 0).sum() > 50 and (m0 == UNMATCHED).sum() > 20 and (m0 == IGNORE).sum() > 10
    # float32 depth maps and poses give the same labels (up to points on a threshold)
    od32 = gt_point_matches_depth(k0.float(), k1.float(), depth0[None].float(), depth1[None].float(),
                                  K.float(), K.float(), T01[None].float())
    assert (od32["matches0"] != m0).sum() <= 2


def test_lines_plane_depth_agrees_with_homography():
    K, T01, Hm, depth0, depth1 = plane_scene()
    g = torch.Generator().manual_seed(3)
    L = 40
    c = torch.rand(L, 1, 2, generator=g, dtype=D) * torch.tensor([W - 120, H - 100], dtype=D) + torch.tensor(
        [60, 50], dtype=D)
    a = torch.rand(L, 1, generator=g, dtype=D) * math.pi
    ln = torch.rand(L, 1, generator=g, dtype=D) * 40 + 15
    dv = torch.stack([torch.cos(a), torch.sin(a)], -1) * ln[..., None] / 2
    l0 = torch.cat([c - dv, c + dv], 1)  # [L, 2, 2]
    l1 = torch.from_numpy(hwarp(l0.numpy(), Hm.numpy()))
    # perturb: shift some along their direction (partial overlap), some sideways, drop some
    t = torch.rand(L, 1, 1, generator=g, dtype=D) * 1.2
    dir1 = l1[:, 1:] - l1[:, :1]
    l1[:20] = l1[:20] + t[:20] * dir1[:20]
    l1[20:30] = l1[20:30] + torch.randn(10, 1, 2, generator=g, dtype=D) * 3
    l1 = torch.cat([l1[:35], l0[35:] + 5.0])
    valid = torch.ones(1, L, dtype=torch.bool)
    oh = gt_line_matches_homography(l0[None], l1[None], Hm[None], (W, H), (W, H))
    od = gt_line_matches_depth(l0[None], l1[None], depth0[None], depth1[None], K, K, T01[None],
                               valid0=valid, valid1=valid)
    for k in ("line_matches0", "line_matches1", "line_assignment"):
        assert torch.equal(oh[k], od[k]), k
    m0 = od["line_matches0"]
    assert (m0 >= 0).sum() >= 15 and (m0 == UNMATCHED).sum() >= 5


def test_depth_missing_and_out_of_view():
    K, T01, Hm, depth0, depth1 = plane_scene()
    d0 = depth0.clone()
    d0[90:111, 90:111] = 0.0  # a hole around (100, 100)
    p0 = np.array([[100.0, 100.0], [200.0, 150.0], [160.0, 120.0]])
    w = hwarp(p0, Hm)
    p1 = np.array([w[0], w[1] + [0.0, 30.0], w[2]])
    k0 = torch.from_numpy(p0)[None]
    k1 = torch.from_numpy(p1)[None]
    od = gt_point_matches_depth(k0, k1, d0[None], depth1[None], K, K, T01[None])
    # p0[0] has no depth: ignored (never unmatched); its partner p1[0] is ignored too (its
    # projection lands on p0[0], within 5 px one-directionally, but p0[0] is not visible)
    # p0[1]: nearest at 30 px -> unmatched; p1[1] likewise; p0[2] <-> p1[2] exact
    assert od["matches0"].tolist() == [[IGNORE, UNMATCHED, 2]]
    assert od["matches1"].tolist() == [[IGNORE, UNMATCHED, 2]]
    assert od["valid_depth0"].tolist() == [[False, True, True]]
    # a line crossing the hole for more than half its length is ignored; a line projected
    # outside image 1 is unmatched
    l0 = torch.tensor([[[85.0, 100.0], [120.0, 100.0]], [[150.0, 150.0], [250.0, 150.0]]], dtype=D)
    l1 = torch.from_numpy(hwarp(l0.numpy(), Hm.numpy()))
    od = gt_line_matches_depth(l0[None], l1[None], d0[None], depth1[None], K, K, T01[None])
    assert od["line_matches0"].tolist() == [[IGNORE, 1]]
    assert od["line_matches1"].tolist() == [[UNMATCHED, 1]]
    # move camera 1 far sideways: everything projects outside image 1 -> unmatched
    T_far = T01.clone()
    T_far[0, 3] += 50.0
    od = gt_line_matches_depth(l0[None], l1[None], depth0[None], depth1[None], K, K, T_far[None])
    assert od["line_matches0"].tolist() == [[UNMATCHED, UNMATCHED]]
    op = gt_point_matches_depth(k0, k1, depth0[None], depth1[None], K, K, T_far[None])
    assert op["matches0"].tolist() == [[UNMATCHED, UNMATCHED, UNMATCHED]]
    assert not op["visible0"].any()


def test_depth_batched_equals_per_item_and_not_modified():
    K, T01, Hm, depth0, depth1 = plane_scene()
    K2, T2, H2, d02, d12 = plane_scene(tilt=-5.0)
    g = torch.Generator().manual_seed(5)
    kp0 = torch.rand(2, 50, 2, generator=g, dtype=D) * torch.tensor([W, H], dtype=D)
    kp1 = torch.rand(2, 60, 2, generator=g, dtype=D) * torch.tensor([W, H], dtype=D)
    kp1[0, :40] = torch.from_numpy(hwarp(kp0[0, :40].numpy(), Hm.numpy())) + 1.0
    kp1[1, :40] = torch.from_numpy(hwarp(kp0[1, :40].numpy(), H2.numpy())) - 2.0
    dep0, dep1 = torch.stack([depth0, d02]), torch.stack([depth1, d12])
    Ks, Ts = torch.stack([K, K2]), torch.stack([T01, T2])
    mask1 = torch.ones(2, 60, dtype=torch.bool)
    mask1[:, 55:] = False
    args = [kp0, kp1, dep0, dep1, Ks, Ks, Ts]
    copies = [a.clone() for a in args]
    out = gt_point_matches_depth(*args, mask1=mask1)
    for a, c in zip(args, copies, strict=True):
        assert torch.equal(a, c)
    for b in range(2):
        ob = gt_point_matches_depth(*[a[b:b + 1] for a in args], mask1=mask1[b:b + 1])
        for k in ("matches0", "matches1", "assignment"):
            assert torch.equal(out[k][b:b + 1], ob[k])
    assert (out["matches0"] >= 0).sum() > 40
    assert (out["matches1"][:, 55:] == IGNORE).all()


def test_depth_bad_inputs():
    K, T01, Hm, depth0, depth1 = plane_scene()
    kp = torch.rand(1, 5, 2, dtype=D) * 100
    with pytest.raises(ValueError, match="depth1"):
        gt_point_matches_depth(kp, kp, depth0[None], depth1[None].expand(2, H, W), K, K, T01)
    bad = depth0.clone()[None]
    bad[0, 3, 3] = float("nan")
    with pytest.raises(ValueError, match="depth0"):
        gt_point_matches_depth(kp, kp, bad, depth1[None], K, K, T01)
    with pytest.raises(ValueError, match="T_0to1"):
        gt_point_matches_depth(kp, kp, depth0[None], depth1[None], K, K, torch.eye(3, dtype=D))
    with pytest.raises(ValueError, match="singular"):
        gt_point_matches_depth(kp, kp, depth0[None], depth1[None], torch.zeros(3, 3, dtype=D), K, T01)
    with pytest.raises(ValueError, match="lines0"):
        gt_line_matches_depth(kp, kp, depth0[None], depth1[None], K, K, T01)
