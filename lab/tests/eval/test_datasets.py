"""Dataset loaders: shared data (skipped when absent) and tiny layouts written into tmp_path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightgluestick_lab.eval import datasets as ds


def _write_png(path, w=40, h=30, value=128):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((h, w, 3), value, np.uint8))


def _write_h(path, H):
    path.write_text("\n".join(" ".join(f"{v:.10e}" for v in row) for row in H) + "\n")


# ----------------------------------------------------------------------------- tiny HPatches layout
def _tiny_hpatches(root, seqs=("i_ajuntament", "v_boat", "v_talent")):
    rng = np.random.default_rng(0)
    hs = {}
    for seq in seqs:
        for k in range(1, 7):
            _write_png(root / seq / f"{k}.ppm")
        for k in range(2, 7):
            H = np.eye(3) + 0.01 * rng.standard_normal((3, 3))
            H[2, 2] = 2.0  # scaled on purpose: the loader normalises to H[2, 2] == 1
            _write_h(root / seq / f"H_1_{k}", H)
            hs[(seq, k)] = H
    return hs


def test_hpatches_tiny_layout(tmp_path):
    hs = _tiny_hpatches(tmp_path)
    pairs = ds.hpatches(tmp_path)
    # v_talent is one of the 8 large sequences of the protocol: skipped
    assert [p.name for p in pairs] == [f"{s}/1-{k}" for s in ("i_ajuntament", "v_boat") for k in range(2, 7)]
    for p in pairs:
        seq, k = p.meta["sequence"], p.meta["index"][1]
        assert p.H_0to1.shape == (3, 3) and p.H_0to1.dtype == np.float64
        np.testing.assert_allclose(p.H_0to1, hs[(seq, k)] / hs[(seq, k)][2, 2], rtol=1e-9)
        assert p.image0_path.name == "1.ppm" and p.image1_path.name == f"{k}.ppm"
        assert p.meta["kind"] == ("illumination" if seq.startswith("i_") else "viewpoint")
    assert len(ds.hpatches(tmp_path, skip_large=False)) == 15


def test_hpatches_illum_same_layout(tmp_path):
    _tiny_hpatches(tmp_path, seqs=("i_a",))
    assert len(ds.hpatches_illum_240x320(tmp_path)) == 5


def test_hpatches_missing_pairs_and_root(tmp_path):
    (tmp_path / "SOURCE.md").write_text("empty")
    with pytest.raises(ds.DatasetNotFoundError, match="no pairs found"):
        ds.hpatches(tmp_path)
    missing = tmp_path / "nope"
    with pytest.raises(ds.DatasetNotFoundError, match=str(missing)):
        ds.hpatches(missing)


def test_bad_homography_file(tmp_path):
    _tiny_hpatches(tmp_path, seqs=("i_a",))
    (tmp_path / "i_a" / "H_1_3").write_text("1 2 3\n4 5\n")
    with pytest.raises(ValueError, match="expected 3x3"):
        ds.hpatches(tmp_path)


def test_registry_and_unknown_name():
    assert {"hpatches", "hpatches_illum_240x320", "oxford_affine", "evd", "line_matching_benchmark",
            "scannet_sample", "synthetic_homography"} <= set(ds.DATASETS)
    with pytest.raises(ValueError, match="unknown dataset 'nope'"):
        ds.load_dataset("nope")


def test_line_groups_parsing(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("(0) (1)\n(2,3) (0,4,5)\n\n")
    groups = ds.read_line_groups(f, 4, 6)
    assert [(a.tolist(), b.tolist()) for a, b in groups] == [([0], [1]), ([2, 3], [0, 4, 5])]
    with pytest.raises(ValueError, match="out of range"):
        ds.read_line_groups(f, 3, 6)
    f.write_text("(0) 1\n")
    with pytest.raises(ValueError, match="two groups"):
        ds.read_line_groups(f, 4, 6)


def test_line_gt_is_correct_many_to_many():
    seg = np.zeros((6, 2, 2))
    gt = ds.LineGT("lsd", seg, seg, [(np.array([0, 1]), np.array([2])), (np.array([3]), np.array([4, 5]))],
                   np.array([[0, 2], [1, 2], [3, 4], [3, 5]]), 2)
    np.testing.assert_array_equal(gt.is_correct(np.array([[0, 2], [1, 2], [3, 5], [0, 4], [2, 2]])),
                                  [True, True, True, False, False])


# ----------------------------------------------------------------------------- shared data
def _need(data_dir, name):
    path = data_dir / name
    if not path.is_dir():
        pytest.skip(f"shared data not found: {path}")
    return path


def test_oxford_affine_shared(data_dir):
    root = _need(data_dir, "oxford_affine")
    pairs = ds.oxford_affine(root)
    assert len(pairs) == 20
    assert {p.meta["sequence"] for p in pairs} == {"bikes", "boat", "graf", "leuven"}
    for p in pairs:
        assert p.image0_path.is_file() and p.image1_path.is_file()
        assert p.H_0to1.shape == (3, 3) and p.H_0to1[2, 2] == pytest.approx(1.0)
    graf13 = next(p for p in pairs if p.name == "graf/1-3")
    raw = ds.read_matrix(root / "graf" / "H1to3p")
    np.testing.assert_allclose(graf13.H_0to1, raw / raw[2, 2])


def test_evd_shared(data_dir):
    pairs = ds.evd(_need(data_dir, "evd"))
    assert len(pairs) == 15
    for p in pairs:
        assert p.image0_path.parent.name == "1" and p.image1_path.parent.name == "2"
        assert p.H_0to1.shape == (3, 3) and np.isfinite(p.H_0to1).all()


def test_scannet_sample_shared(data_dir):
    pairs = ds.scannet_sample(_need(data_dir, "scannet_sample"))
    assert len(pairs) == 15
    for p in pairs:
        assert p.K0.shape == (3, 3) and p.K1.shape == (3, 3) and p.T_0to1.shape == (4, 4)
        R = p.T_0to1[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-3)  # a rotation (5 decimals in the file)
        np.testing.assert_array_equal(p.T_0to1[3], [0, 0, 0, 1])
        assert p.K0[2, 2] == 1 and p.K0[0, 0] > 1000 and p.image0_path.is_file()


def test_line_matching_benchmark_shared(data_dir):
    root = _need(data_dir, "line_matching_benchmark")
    pairs = ds.line_matching_benchmark(root)
    assert len(pairs) == 15
    by_name = {p.name: p for p in pairs}
    # EDLines GT for the two pairs whose LSD GT is broken upstream, LSD elsewhere
    assert by_name["leuven"].gt_line_matches.detector == "ed" and by_name["ubc"].gt_line_matches.detector == "ed"
    assert by_name["boat"].gt_line_matches.detector == "lsd"
    assert by_name["leuven"].meta["line_gt"]["lsd"] is None
    for p in pairs:
        g = p.gt_line_matches
        assert g.segments0.shape[1:] == (2, 2) and g.segments1.shape[1:] == (2, 2)
        assert len(g.groups) > 0 and g.num_gt >= len(g.groups)
        assert g.matches[:, 0].max() < len(g.segments0) and g.matches[:, 1].max() < len(g.segments1)
        assert g.matches.min() >= 0
        assert p.meta["line_gt"]["ed"].detector == "ed"
    boat = by_name["boat"].gt_line_matches
    assert len(boat.groups) == 134  # rows of boat/lsd_GroundTruthMatches.txt
    # the shipped H explains the boat LSD GT (SOURCE.md: median 0.91 px): check the mean distance of
    # the H-projected endpoints of i to the infinite line of j over all GT pairs
    H = by_name["boat"].H_0to1
    s0, s1 = boat.segments0[boat.matches[:, 0]], boat.segments1[boat.matches[:, 1]]
    x = np.concatenate([s0, np.ones((*s0.shape[:2], 1))], -1) @ H.T
    x = x[..., :2] / x[..., 2:]
    d = s1[:, 1] - s1[:, 0]
    n = np.stack([-d[:, 1], d[:, 0]], -1) / np.linalg.norm(d, axis=-1, keepdims=True)
    dist = np.abs(((x - s1[:, :1]) * n[:, None]).sum(-1)).mean(-1)
    assert np.median(dist) < 3.0
    assert by_name["bikes"].H_0to1 is not None  # from ../oxford_affine/bikes/H1to6p
    assert by_name["zubud"].H_0to1 is None
    assert len(ds.line_matching_benchmark(root, detector="lsd")) == 13
    with pytest.raises(ValueError, match="detector"):
        ds.line_matching_benchmark(root, detector="sift")


def test_synthetic_homography_reproducible(tmp_path):
    import cv2

    rng = np.random.default_rng(1)
    for i in range(3):
        small = (rng.random((12, 16, 3)) * 255).astype(np.uint8)
        img = cv2.resize(small, (160, 120), interpolation=cv2.INTER_CUBIC)  # smooth, so resampling is benign
        assert cv2.imwrite(str(tmp_path / f"im{i}.png"), img)
    a = ds.synthetic_homography(tmp_path, n_pairs=4, seed=3, patch_shape=(64, 48))
    b = ds.synthetic_homography(tmp_path, n_pairs=4, seed=3, patch_shape=(64, 48))
    c = ds.synthetic_homography(tmp_path, n_pairs=4, seed=4, patch_shape=(64, 48))
    assert len(a) == 4 and [p.name for p in a] == [p.name for p in b]
    for p, q in zip(a, b, strict=True):
        np.testing.assert_array_equal(p.H_0to1, q.H_0to1)
    assert not all(np.allclose(p.H_0to1, q.H_0to1) for p, q in zip(a, c, strict=True))
    im0, im1 = a[0].images()
    assert im0.shape == (48, 64, 3) and im1.shape == (48, 64, 3)
    # the patches are related by H_0to1: warping patch 0 with H reproduces patch 1 where both are valid
    warped = cv2.warpPerspective(im0, a[0].H_0to1, (64, 48))
    mask = cv2.warpPerspective(np.ones((48, 64), np.float32), a[0].H_0to1, (64, 48)) > 0.999
    mask &= cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert mask.sum() > 100
    corr = np.corrcoef(warped[mask].ravel(), im1[mask].ravel())[0, 1]
    assert corr > 0.9
    with pytest.raises(ValueError, match="n_pairs"):
        ds.synthetic_homography(tmp_path, n_pairs=0)


# ----------------------------------------------------------------------------- large scale / large rotation
def _corners(pw, ph):
    return np.array([[0, 0], [pw - 1, 0], [pw - 1, ph - 1], [0, ph - 1]], np.float64)


def test_zoom_sampler_range_and_geometry():
    """View 1 = a region of view 0 that is s = 2..8 times smaller (linear), scaled up; checked numerically."""
    from lightgluestick_lab.sampling import sample_zoom_homographies, warp_points_np

    W, H, pw, ph = 480, 360, 640, 480
    scales = []
    for k in range(400):
        H0, H1, s = sample_zoom_homographies((W, H), (pw, ph), np.random.default_rng([7, k]))
        Hm = H1 @ np.linalg.inv(H0)
        Hm /= Hm[2, 2]
        np.testing.assert_allclose(Hm[:2, :2], s * np.eye(2), atol=1e-9)  # pure zoom, no rotation / shear
        np.testing.assert_allclose(Hm[2], [0, 0, 1], atol=1e-12)
        # the patch of view 1 seen in view 0: a region (pw-1)/s x (ph-1)/s inside view 0
        back = warp_points_np(_corners(pw, ph), np.linalg.inv(Hm))
        size = back.max(0) - back.min(0)
        np.testing.assert_allclose(size, [(pw - 1) / s, (ph - 1) / s], rtol=1e-9)
        assert back.min() >= -1e-9 and (back.max(0) <= [pw - 1 + 1e-9, ph - 1 + 1e-9]).all()
        # both views sample inside the source image
        for Hv in (H0, H1):
            src = warp_points_np(_corners(pw, ph), np.linalg.inv(Hv))
            assert src.min() >= -1e-9 and (src.max(0) <= [W - 1 + 1e-9, H - 1 + 1e-9]).all()
        scales.append(s)
    scales = np.array(scales)
    assert scales.min() >= 2.0 and scales.max() <= 8.0
    assert scales.min() < 2.1 and scales.max() > 7.6  # the whole range is drawn
    assert 0.4 < np.mean(scales < 4.0) < 0.6  # log-uniform: half the draws below sqrt(2 * 8) = 4
    with pytest.raises(ValueError, match="min_scale"):
        sample_zoom_homographies((W, H), (pw, ph), np.random.default_rng(0), min_scale=0.5)


def test_rotation_sampler_range_and_geometry():
    """In-plane rotation about the patch centre, up to 180 degrees both ways, no view outside the source."""
    from lightgluestick_lab.sampling import sample_rotation_homographies, warp_points_np

    W, H, pw, ph = 480, 360, 640, 480
    angles = []
    for k in range(400):
        H0, H1, a = sample_rotation_homographies((W, H), (pw, ph), np.random.default_rng([7, k]))
        Hm = H1 @ np.linalg.inv(H0)
        Hm /= Hm[2, 2]
        A = Hm[:2, :2]
        np.testing.assert_allclose(A @ A.T, np.eye(2), atol=1e-9)  # a rotation: same scale, no shear
        assert np.linalg.det(A) == pytest.approx(1.0)
        assert math.degrees(math.atan2(A[1, 0], A[0, 0])) == pytest.approx(a, abs=1e-9)
        pc = np.array([(pw - 1) / 2, (ph - 1) / 2])
        np.testing.assert_allclose(warp_points_np(pc, Hm), pc, atol=1e-9)  # about the patch centre
        for Hv in (H0, H1):
            src = warp_points_np(_corners(pw, ph), np.linalg.inv(Hv))
            assert src.min() >= 0 and (src.max(0) <= [W - 1, H - 1]).all()
        angles.append(a)
    angles = np.array(angles)
    assert angles.min() >= -180 and angles.max() <= 180
    assert angles.min() < -170 and angles.max() > 170  # both directions, up to 180
    assert (np.abs(angles) > 90).mean() > 0.4  # uniform in [-180, 180]: about half beyond 90
    with pytest.raises(ValueError, match="max_angle"):
        sample_rotation_homographies((W, H), (pw, ph), np.random.default_rng(0), max_angle=200)


def _smooth_images(folder, n=3):
    import cv2

    rng = np.random.default_rng(1)
    for i in range(n):
        small = (rng.random((12, 16, 3)) * 255).astype(np.uint8)
        img = cv2.resize(small, (160, 120), interpolation=cv2.INTER_CUBIC)
        assert cv2.imwrite(str(folder / f"im{i}.png"), img)


@pytest.mark.parametrize("loader,key", [(ds.synthetic_large_scale, "scale"), (ds.synthetic_large_rotation, "angle")])
def test_large_scale_rotation_loaders(tmp_path, loader, key):
    import cv2

    _smooth_images(tmp_path)
    a = loader(tmp_path, n_pairs=12, seed=3, patch_shape=(64, 48))
    b = loader(tmp_path, n_pairs=12, seed=3, patch_shape=(64, 48))
    assert len(a) == 12 and [p.name for p in a] == [p.name for p in b]
    for p, q in zip(a, b, strict=True):
        np.testing.assert_array_equal(p.H_0to1, q.H_0to1)
    values = np.array([p.meta[key] for p in a])
    for p in a:  # the recorded value is the one in H
        A = p.H_0to1[:2, :2]
        got = A[0, 0] if key == "scale" else math.degrees(math.atan2(A[1, 0], A[0, 0]))
        assert got == pytest.approx(p.meta[key], abs=1e-9)
    if key == "scale":
        assert (values >= 2).all() and (values <= 8).all()
    else:
        assert (np.abs(values) <= 180).all() and (values < 0).any() and (values > 0).any()
    im0, im1 = a[0].images()
    assert im0.shape == (48, 64, 3) and im1.shape == (48, 64, 3)
    warped = cv2.warpPerspective(im0, a[0].H_0to1, (64, 48))  # patch 0 warped by H reproduces patch 1
    mask = cv2.warpPerspective(np.ones((48, 64), np.float32), a[0].H_0to1, (64, 48)) > 0.999
    mask &= cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert mask.sum() > 100 and np.corrcoef(warped[mask].ravel(), im1[mask].ravel())[0, 1] > 0.9
    with pytest.raises(ValueError, match="n_pairs"):
        loader(tmp_path, n_pairs=0)
    assert {"synthetic_large_scale", "synthetic_large_rotation"} <= set(ds.DATASETS)


def test_large_scale_rotation_use_val_scenes(data_dir):
    root = data_dir / "line_images"
    val = {r.strip() for r in (root / "val.txt").read_text().splitlines() if r.strip()}
    for loader in (ds.synthetic_large_scale, ds.synthetic_large_rotation):
        pairs = loader(root)  # the suite's default: 20 pairs of the held-out val.txt scenes
        assert len(pairs) == 20 and len({p.name for p in pairs}) == 20
        assert all(str(p.meta["source"].relative_to(root)) in val for p in pairs)
