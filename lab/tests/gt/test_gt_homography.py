"""Ground truth from a homography (docs/reference.md §2.1, §2.2) on hand-made cases."""

import math

import numpy as np
import pytest
import torch

from lightgluestick_lab.gt import (
    IGNORE,
    UNMATCHED,
    gt_line_matches_homography,
    gt_point_matches_homography,
)
from lightgluestick_lab.gt._common import hungarian_line_labels

D = torch.float64


def translation(tx, ty):
    return torch.tensor([[1.0, 0, tx], [0, 1, ty], [0, 0, 1]], dtype=D)


def rigid(angle_deg, tx, ty):
    a = math.radians(angle_deg)
    return torch.tensor(
        [[math.cos(a), -math.sin(a), tx], [math.sin(a), math.cos(a), ty], [0, 0, 1]], dtype=D
    )


def perspective():
    return torch.tensor([[0.9, 0.05, 20.0], [-0.04, 1.1, -10.0], [2e-4, -1e-4, 1.0]], dtype=D)


def hwarp(p, H):
    """Reference warp in numpy (independent of the package)."""
    p = np.asarray(p, dtype=np.float64)
    q = np.concatenate([p, np.ones_like(p[..., :1])], -1) @ np.asarray(H, dtype=np.float64).T
    return q[..., :2] / q[..., 2:]


def T(x):
    return torch.as_tensor(np.asarray(x), dtype=D)


# ------------------------------------------------------------------------------------------
# points
# ------------------------------------------------------------------------------------------
def test_points_exact_positives_perspective():
    H = perspective()
    p0 = np.array([[10.0, 20.0], [300.0, 40.0], [120.0, 400.0], [500.0, 300.0]])
    p1 = hwarp(p0, H)[[2, 0, 3, 1]]  # permuted: p0[i] <-> p1[perm^-1[i]]
    out = gt_point_matches_homography(T(p0)[None], T(p1)[None], H[None])
    assert out["matches0"].tolist() == [[1, 3, 0, 2]]
    assert out["matches1"].tolist() == [[2, 0, 3, 1]]
    assert out["matches0"].dtype == torch.int64
    a = out["assignment"][0]
    assert a.dtype == torch.bool and a.sum() == 4
    assert a[0, 1] and a[1, 3] and a[2, 0] and a[3, 2]
    np.testing.assert_allclose(out["proj_0to1"][0].numpy(), hwarp(p0, H), atol=1e-9)


def test_points_threshold_cases_rigid():
    # an isometry keeps the distances of both directions equal, so the labels are hand-computable
    H = rigid(30.0, 100.0, -20.0)
    p0 = np.array(
        [
            [100.0, 100.0],  # 0: exact -> positive with 0
            [200.0, 100.0],  # 1: two points of image 1 at 0.5 px and 2 px -> 1 positive, 2 ignored
            [100.0, 300.0],  # 2: nearest at 4 px -> ignore (not < 3, not > 5)
            [300.0, 300.0],  # 3: nearest at 6 px -> unmatched
            [400.0, 100.0],  # 4: nearest at 2.5 px -> positive
        ]
    )
    w = hwarp(p0, H)
    p1 = np.array(
        [
            w[0],
            w[1] + [0.5, 0.0],
            w[1] + [0.0, 2.0],  # 2 px from w[1] but w[1]'s nearest is p1[1]: fails mutual NN
            w[2] + [4.0, 0.0],
            w[3] + [0.0, -6.0],
            w[4] + [1.5, 2.0],  # 2.5 px
            [900.0, 900.0],  # far from everything -> unmatched
        ]
    )
    out = gt_point_matches_homography(T(p0)[None], T(p1)[None], H[None])
    assert out["matches0"].tolist() == [[0, 1, IGNORE, UNMATCHED, 5]]
    assert out["matches1"].tolist() == [[0, 1, IGNORE, IGNORE, UNMATCHED, 4, UNMATCHED]]


def test_points_strict_thresholds_translation():
    # integer translation in float64: distances are exact, thresholds are strict (< 3², > 5²)
    H = translation(7.0, -3.0)
    p0 = np.array([[10.0, 10.0], [100.0, 10.0], [200.0, 10.0], [300.0, 10.0]])
    off = np.array([[2.999, 0.0], [3.0, 0.0], [5.0, 0.0], [5.001, 0.0]])
    p1 = p0 + [7.0, -3.0] + off
    out = gt_point_matches_homography(T(p0)[None], T(p1)[None], H[None])
    assert out["matches0"].tolist() == [[0, IGNORE, IGNORE, UNMATCHED]]
    # custom thresholds
    out = gt_point_matches_homography(T(p0)[None], T(p1)[None], H[None], pos_th=5.5, neg_th=6.0)
    assert out["matches0"].tolist() == [[0, 1, 2, 3]]


def test_points_symmetric_max_distance():
    # scaling by 2: a 2 px offset in image 1 is 1 px in image 0; dist = max(4, 1) = 4 < 9 -> positive;
    # a 4 px offset: max(16, 4) = 16 -> not positive, dist0 = 16 < 25 -> ignore; image 1 side:
    # dist1 = 4 -> ignore too. A 12 px offset: dist0 = 144 > 25 -> unmatched in image 0 but
    # dist1 = 36 > 25 -> unmatched in image 1 as well; 8 px: dist0 = 64 (unmatched), dist1 = 16 (ignore)
    H = torch.tensor([[2.0, 0, 0], [0, 2.0, 0], [0, 0, 1]], dtype=D)
    p0 = np.array([[10.0, 10.0], [100.0, 10.0], [200.0, 10.0], [300.0, 10.0]])
    p1 = p0 * 2 + np.array([[2.0, 0], [4.0, 0], [12.0, 0], [8.0, 0]])
    out = gt_point_matches_homography(T(p0)[None], T(p1)[None], H[None])
    assert out["matches0"].tolist() == [[0, IGNORE, UNMATCHED, UNMATCHED]]
    assert out["matches1"].tolist() == [[0, IGNORE, UNMATCHED, IGNORE]]


def test_points_masks_padded():
    H = translation(5.0, 5.0)
    p0 = T([[10.0, 10.0], [50.0, 50.0], [float("nan"), 0.0]])[None]  # third: padding, NaN allowed
    p1 = T([[15.0, 15.0], [55.0, 55.0], [55.0, 55.0]])[None]
    mask0 = torch.tensor([[True, True, False]])
    mask1 = torch.tensor([[True, False, True]])  # p1[1] (the true partner of p0[1]) is padding
    out = gt_point_matches_homography(p0, p1, H[None], mask0=mask0, mask1=mask1)
    # p0[1]'s only neighbour is padded -> p1[2] (same place) is a valid exact partner
    assert out["matches0"].tolist() == [[0, 2, IGNORE]]
    assert out["matches1"].tolist() == [[0, IGNORE, 1]]
    assert not out["assignment"][0, 2].any() and not out["assignment"][0, :, 1].any()
    # the padded partner alone: p0[1] becomes unmatched
    mask1 = torch.tensor([[True, False, False]])
    out = gt_point_matches_homography(p0, p1, H[None], mask0=mask0, mask1=mask1)
    assert out["matches0"].tolist() == [[0, UNMATCHED, IGNORE]]
    assert out["matches1"].tolist() == [[0, IGNORE, IGNORE]]


def test_points_empty():
    H = translation(1.0, 1.0)[None]
    out = gt_point_matches_homography(torch.zeros(1, 0, 2, dtype=D), T([[[1.0, 2.0]]]), H)
    assert out["matches0"].shape == (1, 0) and out["matches1"].tolist() == [[UNMATCHED]]
    assert out["assignment"].shape == (1, 0, 1)
    out = gt_point_matches_homography(T([[[1.0, 2.0]]]), torch.zeros(1, 0, 2, dtype=D), H,
                                      mask0=torch.tensor([[False]]))
    assert out["matches0"].tolist() == [[IGNORE]]


def test_points_batched_equals_per_item_and_float32():
    g = torch.Generator().manual_seed(0)
    B, N, M = 3, 60, 70
    Hs = torch.stack([perspective(), rigid(10, 5, 3), translation(-4, 2)])
    kp0 = torch.rand(B, N, 2, generator=g, dtype=D) * 400
    kp1 = torch.rand(B, M, 2, generator=g, dtype=D) * 400
    # make about half of them true matches with noise up to 6 px
    w = torch.stack([torch.from_numpy(hwarp(kp0[b, :35].numpy(), Hs[b])) for b in range(B)])
    kp1[:, :35] = w + (torch.rand(B, 35, 2, generator=g, dtype=D) - 0.5) * 8
    mask0 = torch.rand(B, N, generator=g) > 0.1
    mask1 = torch.rand(B, M, generator=g) > 0.1
    out = gt_point_matches_homography(kp0, kp1, Hs, mask0=mask0, mask1=mask1)
    for b in range(B):
        ob = gt_point_matches_homography(kp0[b:b + 1], kp1[b:b + 1], Hs[b], mask0=mask0[b:b + 1],
                                         mask1=mask1[b:b + 1])
        for k in ("matches0", "matches1", "assignment"):
            assert torch.equal(out[k][b:b + 1], ob[k])
    m0 = out["matches0"]
    assert (m0 >= 0).sum() > 20 and (m0 == UNMATCHED).sum() > 10 and (m0 == IGNORE).sum() > 5
    # consistency: matches0 and matches1 are inverse of each other, assignment = positives
    for b in range(B):
        for i, j in enumerate(m0[b].tolist()):
            if j >= 0:
                assert out["matches1"][b, j] == i and out["assignment"][b, i, j]
    assert out["assignment"].sum() == (m0 >= 0).sum()
    # float32 gives the same labels (no point sits on a threshold here)
    out32 = gt_point_matches_homography(kp0.float(), kp1.float(), Hs.float(), mask0=mask0, mask1=mask1)
    assert (out32["matches0"] != m0).sum() <= 1


def test_points_inputs_not_modified():
    kp0 = torch.rand(1, 10, 2, dtype=D) * 100
    kp1 = torch.rand(1, 12, 2, dtype=D) * 100
    H = perspective()[None]
    kp0[0, 3] = float("nan")
    mask0 = torch.ones(1, 10, dtype=torch.bool)
    mask0[0, 3] = False
    copies = [t.clone() for t in (kp0, kp1, H, mask0)]
    gt_point_matches_homography(kp0, kp1, H, mask0=mask0)
    for a, b in zip((kp0, kp1, H, mask0), copies, strict=True):
        assert torch.equal(a, b) or (torch.isnan(a) == torch.isnan(b)).all()
    assert torch.isnan(kp0[0, 3]).all()


def test_points_bad_inputs():
    kp0 = torch.rand(2, 5, 2)
    kp1 = torch.rand(2, 6, 2)
    H = torch.eye(3).expand(2, 3, 3)
    with pytest.raises(ValueError, match="kp0"):
        gt_point_matches_homography(torch.rand(2, 5, 3), kp1, H)
    with pytest.raises(ValueError, match="batch size"):
        gt_point_matches_homography(kp0, torch.rand(3, 6, 2), H)
    with pytest.raises(ValueError, match="H_0to1"):
        gt_point_matches_homography(kp0, kp1, torch.eye(3).expand(3, 3, 3))
    Hn = H.clone()
    Hn[1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        gt_point_matches_homography(kp0, kp1, Hn)
    with pytest.raises(ValueError, match="singular"):
        gt_point_matches_homography(kp0, kp1, torch.zeros(2, 3, 3))
    with pytest.raises(TypeError, match="floating"):
        gt_point_matches_homography(kp0.long(), kp1, H)
    with pytest.raises(TypeError):
        gt_point_matches_homography(kp0.numpy(), kp1, H)
    with pytest.raises(ValueError, match="mask0"):
        gt_point_matches_homography(kp0, kp1, H, mask0=torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(TypeError, match="mask1"):
        gt_point_matches_homography(kp0, kp1, H, mask1=torch.ones(2, 6))
    bad = kp0.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        gt_point_matches_homography(bad, kp1, H)
    with pytest.raises(ValueError, match="pos_th"):
        gt_point_matches_homography(kp0, kp1, H, pos_th=6.0, neg_th=5.0)
    with pytest.raises(ValueError, match="neg_th"):
        gt_point_matches_homography(kp0, kp1, H, neg_th=-1.0)


# ------------------------------------------------------------------------------------------
# lines
# ------------------------------------------------------------------------------------------
SIZE = (640, 480)


def seg(x0, y0, x1, y1):
    return [[x0, y0], [x1, y1]]


def warp_seg(s, H):
    return hwarp(np.asarray(s, dtype=np.float64), H).tolist()


def portion(s, t0, t1):
    """The part of segment s between the fractions t0 and t1 of its length."""
    a, b = np.asarray(s[0], float), np.asarray(s[1], float)
    return [(a + t0 * (b - a)).tolist(), (a + t1 * (b - a)).tolist()]


def line_gt(l0, l1, H, **kw):
    return gt_line_matches_homography(T(l0)[None], T(l1)[None], H[None], SIZE, SIZE, **kw)


def test_lines_hand_made_pair():
    H = torch.tensor([[1.02, 0.01, 6.0], [-0.01, 0.98, 4.0], [1e-5, 2e-5, 1.0]], dtype=D)
    A = seg(50, 50, 250, 60)  # full overlap
    Bp = seg(50, 150, 250, 150)  # 30 % overlap both ways
    C = seg(50, 250, 250, 250)  # 10 % overlap both ways
    Dv = seg(300, 100, 300, 300)  # partner 4 px off perpendicular -> still a match
    E = seg(400, 100, 400, 300)  # partner 7 px off -> unmatched
    l0 = [A, Bp, C, Dv, E]
    l1 = [
        warp_seg(A, H),
        warp_seg(portion(Bp, 0.7, 1.7), H),
        warp_seg(portion(C, 0.9, 1.9), H),
        warp_seg([[304, 100], [304, 300]], H),
        warp_seg([[407, 100], [407, 300]], H),
    ]
    out = line_gt(l0, l1, H)
    assert out["line_matches0"].tolist() == [[0, 1, UNMATCHED, 3, UNMATCHED]]
    assert out["line_matches1"].tolist() == [[0, 1, UNMATCHED, 3, UNMATCHED]]
    assert out["line_assignment"].sum() == 3 and out["line_matches0"].dtype == torch.int64
    # 30 % overlap: the samples of Bp inside the partner are those with k/49 >= 0.7, k = 35..49
    # -> 15 > 10. With overlap_th = 0.3 (threshold 15, strict) the pair is not a candidate.
    out = line_gt(l0, l1, H, overlap_th=0.3)
    assert out["line_matches0"][0, 1] == UNMATCHED and out["line_matches0"][0, 0] == 0
    # a 3 px perpendicular threshold drops the 4 px pair
    out = line_gt(l0, l1, H, perp_th=3.0)
    assert out["line_matches0"][0, 3] == UNMATCHED


def test_lines_out_of_view():
    H = translation(-300.0, 0.0)
    # A maps to x in [-280, 20]: 280/300 of its samples fall outside image 1
    A = seg(20, 100, 320, 100)
    # its visible part, seen in image 1 (x in [0, 20])
    l1 = [seg(0, 100, 20, 100), seg(100, 300, 300, 300)]
    B = seg(400, 300, 600, 300)  # maps onto l1[1] exactly
    out = line_gt([A, B], l1, H)
    assert out["line_matches0"].tolist() == [[UNMATCHED, 1]]
    assert out["line_matches1"].tolist() == [[UNMATCHED, 1]]
    # with min_visibility = 0.05, A (7 % in view) is not out of view and matches l1[0]:
    # samples of l1[0] warped back lie on A (50 close), samples of A on l1[0]: x in [20, 40], k <= 3.3
    # -> 4 samples, below 50 * 0.2: still unmatched -- so lower the overlap too
    out = line_gt([A, B], l1, H, min_visibility=0.05, overlap_th=0.05)
    assert out["line_matches0"].tolist() == [[0, 1]]


def test_lines_two_candidates_hungarian_picks_better():
    H = translation(3.0, -2.0)
    A = seg(100, 100, 400, 100)
    full = warp_seg(A, H)
    half = warp_seg(portion(A, 0.0, 0.5), H)
    # counts: A vs full: 50 and 50 (product 2500); A vs half: 50 samples of half on A, 25 of A on half
    # (product 1250) -> the Hungarian keeps `full`; `half` is a candidate but unassigned -> unmatched
    out = line_gt([A], [half, full], H)
    assert out["line_matches0"].tolist() == [[1]]
    assert out["line_matches1"].tolist() == [[UNMATCHED, 0]]


def test_lines_one_to_one():
    H = translation(0.0, 0.0)
    full = seg(100, 200, 500, 200)
    left = portion(full, 0.0, 0.45)
    right = portion(full, 0.5, 1.0)
    out = line_gt([left, right], [full], H)
    m0 = out["line_matches0"][0].tolist()
    assert sorted(m0) == [UNMATCHED, 0]  # only one of the two halves gets `full`
    # the larger overlap wins: right (25 samples of full on it, 50 of it on full) vs left (23)
    assert m0 == [UNMATCHED, 0] and out["line_matches1"].tolist() == [[1]]
    assert out["line_assignment"].sum(1).max() <= 1 and out["line_assignment"].sum(2).max() <= 1


def test_hungarian_beats_greedy():
    # counts chosen so that the greedy best pair (0, 0) is not in the optimal assignment:
    # products: (0,0) 2500, (0,1) 2000, (1,0) 2000, (1,1) 0 -> optimum {(0,1), (1,0)} = 4000
    close0 = torch.tensor([[[50, 40], [40, 0]]])
    close1_t = torch.tensor([[[50, 50], [50, 0]]])
    mask_close = close0 * close1_t > 0
    f = torch.zeros(1, 2, dtype=torch.bool)
    m0, m1, pos = hungarian_line_labels(close0, close1_t, mask_close, f, f, f, f)
    assert m0.tolist() == [[1, 0]] and m1.tolist() == [[1, 0]]
    # an ignored row takes no part: row 1 ignored -> row 0 gets its best column
    ign = torch.tensor([[False, True]])
    m0, m1, pos = hungarian_line_labels(close0, close1_t, mask_close, f, f, ign, f)
    assert m0.tolist() == [[0, IGNORE]] and m1.tolist() == [[0, UNMATCHED]]


def test_lines_padding_and_label_order():
    H = translation(2.0, 2.0)
    A = seg(100, 100, 300, 100)
    Bo = seg(100, 300, 300, 300)
    l0 = [A, Bo, [[float("nan"), 0.0], [0.0, 0.0]]]
    l1 = [warp_seg(A, H), warp_seg(Bo, H), seg(10, 400, 200, 400)]
    valid0 = torch.tensor([[True, True, False]])
    valid1 = torch.tensor([[False, True, True]])
    out = gt_line_matches_homography(T(l0)[None], T(l1)[None], H[None], SIZE, SIZE,
                                     valid0=valid0, valid1=valid1)
    assert out["line_matches0"].tolist() == [[UNMATCHED, 1, IGNORE]]
    assert out["line_matches1"].tolist() == [[IGNORE, 1, UNMATCHED]]


def test_lines_clipping_and_degenerate():
    H = translation(0.0, 0.0)
    # a segment sticking out of image 0 is clipped to [0, 639]: it matches its in-image copy
    A = seg(-100, 100, 300, 100)
    P = seg(5, 200, 5, 200)  # zero length: never close to anything -> unmatched
    out = line_gt([A, P], [seg(0, 100, 300, 100), seg(5, 200, 5, 200)], H)
    assert out["line_matches0"].tolist() == [[0, UNMATCHED]]


def test_lines_empty():
    H = torch.eye(3, dtype=D)[None]
    out = gt_line_matches_homography(torch.zeros(1, 0, 2, 2, dtype=D), T([[seg(1, 1, 50, 50)]]), H,
                                     SIZE, SIZE)
    assert out["line_matches0"].shape == (1, 0) and out["line_matches1"].tolist() == [[UNMATCHED]]
    assert out["line_assignment"].shape == (1, 0, 1)


def _random_lines(g, B, L, scale=(600, 440)):
    c = torch.rand(B, L, 1, 2, generator=g, dtype=D) * torch.tensor(scale, dtype=D) + 20
    ang = torch.rand(B, L, 1, generator=g, dtype=D) * math.pi
    ln = torch.rand(B, L, 1, generator=g, dtype=D) * 80 + 20
    d = torch.stack([torch.cos(ang), torch.sin(ang)], -1) * ln[..., None] / 2
    return torch.cat([c - d, c + d], 2)


def test_lines_batched_equals_per_item_and_per_item_sizes():
    g = torch.Generator().manual_seed(1)
    B, L0, L1 = 3, 40, 45
    Hs = torch.stack([perspective(), rigid(5, 10, -5), translation(3, 4)])
    l0 = _random_lines(g, B, L0)
    l1 = _random_lines(g, B, L1)
    for b in range(B):  # copies of the first 25 lines, warped and jittered
        w = torch.from_numpy(hwarp(l0[b, :25].numpy(), Hs[b]))
        l1[b, :25] = w + (torch.rand(25, 2, 2, generator=g, dtype=D) - 0.5) * 4
    valid1 = torch.ones(B, L1, dtype=torch.bool)
    valid1[:, -3:] = False
    sizes = torch.tensor([[640, 480], [600, 450], [640, 480]], dtype=D)
    out = gt_line_matches_homography(l0, l1, Hs, sizes, SIZE, valid1=valid1)
    for b in range(B):
        ob = gt_line_matches_homography(l0[b:b + 1], l1[b:b + 1], Hs[b:b + 1],
                                        tuple(sizes[b].tolist()), SIZE, valid1=valid1[b:b + 1])
        for k in ("line_matches0", "line_matches1", "line_assignment"):
            assert torch.equal(out[k][b:b + 1], ob[k])
    m0 = out["line_matches0"]
    assert (m0 >= 0).sum() >= 40
    for b in range(B):
        for i, j in enumerate(m0[b].tolist()):
            if j >= 0:
                assert out["line_matches1"][b, j] == i and out["line_assignment"][b, i, j]
    assert (out["line_matches1"][:, -3:] == IGNORE).all()


def test_lines_inputs_not_modified_and_bad_inputs():
    H = perspective()[None]
    l0 = T([[seg(-10, 5, 700, 5)]])[None][0]
    l1 = T([[seg(5, 5, 100, 100)]])[None][0]
    c0, c1, cH = l0.clone(), l1.clone(), H.clone()
    line_gt_out = gt_line_matches_homography(l0, l1, H, SIZE, SIZE)
    assert torch.equal(l0, c0) and torch.equal(l1, c1) and torch.equal(H, cH)
    assert line_gt_out["line_matches0"].shape == (1, 1)
    with pytest.raises(ValueError, match="lines0"):
        gt_line_matches_homography(l0[:, :, 0], l1, H, SIZE, SIZE)
    with pytest.raises(ValueError, match="non-finite"):
        gt_line_matches_homography(l0, l1, torch.full((1, 3, 3), float("nan")), SIZE, SIZE)
    with pytest.raises(ValueError, match="image_size1"):
        gt_line_matches_homography(l0, l1, H, SIZE, (640, 480, 3))
    with pytest.raises(ValueError, match="n_samples"):
        gt_line_matches_homography(l0, l1, H, SIZE, SIZE, n_samples=1)
    with pytest.raises(ValueError, match="overlap_th"):
        gt_line_matches_homography(l0, l1, H, SIZE, SIZE, overlap_th=1.5)
    with pytest.raises(ValueError, match="batch size"):
        gt_line_matches_homography(l0, l1.expand(2, 1, 2, 2), H, SIZE, SIZE)


def test_lines_float32_matches_float64():
    g = torch.Generator().manual_seed(7)
    Hs = perspective()[None]
    l0 = _random_lines(g, 1, 60)
    l1 = torch.from_numpy(hwarp(l0[0].numpy(), Hs[0]))[None] + (torch.rand(1, 60, 2, 2, generator=g,
                                                                           dtype=D) - 0.5) * 6
    o64 = gt_line_matches_homography(l0, l1, Hs, SIZE, SIZE)
    o32 = gt_line_matches_homography(l0.float(), l1.float(), Hs.float(), SIZE, SIZE)
    assert (o64["line_matches0"] >= 0).sum() > 30
    assert (o32["line_matches0"] != o64["line_matches0"]).sum() <= 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_equals_cpu():
    g = torch.Generator().manual_seed(2)
    Hs = torch.stack([perspective(), rigid(10, 5, 3)]).float()
    kp0 = torch.rand(2, 200, 2, generator=g) * 400
    kp1 = kp0 + (torch.rand(2, 200, 2, generator=g) - 0.5) * 10
    kp1 = torch.stack([torch.from_numpy(hwarp(kp1[b].double().numpy(), Hs[b].double())).float()
                       for b in range(2)])
    l0 = _random_lines(g, 2, 50).float()
    l1 = torch.stack([torch.from_numpy(hwarp(l0[b].double().numpy(), Hs[b].double())).float()
                      for b in range(2)])
    cpu_p = gt_point_matches_homography(kp0, kp1, Hs)
    gpu_p = gt_point_matches_homography(kp0.cuda(), kp1.cuda(), Hs.cuda())
    assert gpu_p["matches0"].device.type == "cuda"
    assert (gpu_p["matches0"].cpu() != cpu_p["matches0"]).sum() <= 2
    cpu_l = gt_line_matches_homography(l0, l1, Hs, SIZE, SIZE)
    gpu_l = gt_line_matches_homography(l0.cuda(), l1.cuda(), Hs.cuda(), SIZE, SIZE)
    assert gpu_l["line_matches0"].device.type == "cuda"
    assert (gpu_l["line_matches0"].cpu() != cpu_l["line_matches0"]).sum() <= 1


def _read_lmb_groups(path):
    import re

    pairs = set()
    for row in open(path):
        g = re.findall(r"\(([^)]*)\)", row)
        if len(g) == 2:
            a = [int(v) for v in g[0].split(",")]
            b = [int(v) for v in g[1].split(",")]
            pairs.update((i, j) for i in a for j in b)
    return pairs


def test_lines_real_pair_agrees_with_manual_gt(data_dir):
    # line_matching_benchmark shop_scale (EDLines): real segments, shipped H (image 1 -> 6) and
    # manually checked correspondences. Our GT is one-to-one and the manual one many-to-many, so
    # compare the precision of ours w.r.t. the manual pairs: it is 55/57 (96 %) here; a wrong
    # warp direction or convention would fall far below.
    d = data_dir / "line_matching_benchmark" / "shop_scale"
    if not d.exists():
        pytest.skip(f"{d} not found")
    import cv2

    l0 = np.loadtxt(d / "ed1.txt").reshape(-1, 2, 2)
    l1 = np.loadtxt(d / "ed6.txt").reshape(-1, 2, 2)
    H = np.loadtxt(d / "H1to6p")
    s0 = cv2.imread(str(d / "img1.png"), cv2.IMREAD_GRAYSCALE).shape[::-1]
    s1 = cv2.imread(str(d / "img6.png"), cv2.IMREAD_GRAYSCALE).shape[::-1]
    manual = _read_lmb_groups(d / "ed_GroundTruthMatches.txt")
    out = gt_line_matches_homography(T(l0)[None], T(l1)[None], T(H)[None], s0, s1)
    pos = [(i, j) for i, j in enumerate(out["line_matches0"][0].tolist()) if j >= 0]
    agree = sum(p in manual for p in pos)
    assert len(pos) >= 45 and agree / len(pos) >= 0.9
    # the inverse problem (image 6 -> 1 with H^-1) gives the transposed labels
    inv = gt_line_matches_homography(T(l1)[None], T(l0)[None], torch.linalg.inv(T(H))[None], s1, s0)
    assert torch.equal(inv["line_matches0"], out["line_matches1"])


def test_half_precision_inputs_are_computed_in_float32():
    # squared distances of 640 px overflow float16: the GT must still be right for AMP inputs
    H = translation(2.0, 1.0)
    p0 = torch.tensor([[[600.0, 400.0], [10.0, 10.0], [300.0, 30.0]]])
    p1 = p0 + torch.tensor([2.0, 1.0]) + torch.tensor([[[0.5, 0.0], [0.0, 0.0], [9.0, 0.0]]])
    ref = gt_point_matches_homography(p0, p1, H[None].float())
    half = gt_point_matches_homography(p0.half(), p1.half(), H[None].half())
    assert ref["matches0"].tolist() == [[0, 1, UNMATCHED]]
    assert torch.equal(half["matches0"], ref["matches0"]) and half["proj_0to1"].dtype == torch.float32
    l0 = T([[seg(100, 100, 600, 100)]])[None][0]
    lh = gt_line_matches_homography(l0.half(), (l0 + 2.0).half(), H[None].half(), SIZE, SIZE)
    assert lh["line_matches0"].tolist() == [[0]]
