"""The homography sampler of docs/reference.md §1.1: corners, convexity, determinism, H_0to1 vs the warps."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lightgluestick_lab.sampling import (
    center_patch,
    homography_from_corners,
    is_convex,
    sample_homography_corners,
    sample_homography_pair,
    warp_points_np,
)


def _textured(h=300, w=400, seed=0):
    rng = np.random.default_rng(seed)
    img = rng.uniform(0, 1, size=(h // 10, w // 10, 3)).astype(np.float32)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC)  # smooth, so bilinear sampling is accurate
    return np.clip(img, 0, 1)


def test_center_patch_order_and_truncation():
    c = center_patch((101, 51), (50.5, 20.2))
    # left = int(25.25) = 25, bottom = int(15.4) = 15, right = int(75.75) = 75, top = int(35.6) = 35
    assert c.tolist() == [[25, 15], [25, 35], [75, 35], [75, 15]]
    assert center_patch((640, 480)).tolist() == [[0, 0], [0, 480], [640, 480], [640, 0]]


def test_is_convex():
    square = np.array([[0, 0], [0, 1], [1, 1], [1, 0]], float)
    assert is_convex(square, 0.05)
    assert not is_convex(square[::-1], 0.05)  # opposite orientation: z = +1
    dart = np.array([[0, 0], [0, 1], [0.2, 0.2], [1, 0]], float)  # reflex vertex at (0.2, 0.2)
    assert not is_convex(dart, 0.05)
    flat = np.array([[0, 0], [0, 0.03], [1, 0.03], [1, 0]], float)
    # a 1 x 0.03 rectangle: every turn is z = -0.03, convex but thinner than 0.05
    assert not is_convex(flat, 0.05)
    assert is_convex(flat, 0.01)


def test_dlt_maps_corners():
    src = np.array([[10, 20], [15, 300], [390, 280], [370, 5]], float)
    dst = center_patch((640, 480))
    H = homography_from_corners(src, dst)
    assert H[2, 2] == 1.0
    np.testing.assert_allclose(warp_points_np(src, H), dst, atol=1e-8)
    Hcv = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
    np.testing.assert_allclose(H, Hcv / Hcv[2, 2], rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("seed", range(20))
def test_corners_map_to_patch_and_stay_in_image(seed):
    rng = np.random.default_rng(seed)
    W, H = 400, 300
    Hm, corners, coords = sample_homography_corners((W, H), (640, 480), rng)
    np.testing.assert_allclose(warp_points_np(corners, Hm), center_patch((640, 480)), atol=1e-6)
    np.testing.assert_allclose(warp_points_np(center_patch((W, H)), Hm), coords, atol=1e-9)
    assert is_convex(corners / np.array([W, H]), 0.0)  # convexity survives re-centring, rotation, translation
    # the rotation keeps all corners inside [0, W) x [0, H); the translation never pushes them out
    assert np.all(corners >= -1e-9) and np.all(corners <= np.array([W, H]) + 1e-9)


def test_difficulty_zero_is_plain_resize():
    Hm, corners, coords = sample_homography_corners((320, 240), (640, 480), np.random.default_rng(0), difficulty=0.0)
    np.testing.assert_allclose(Hm, np.diag([2.0, 2.0, 1.0]), atol=1e-12)
    np.testing.assert_allclose(coords, center_patch((640, 480)), atol=1e-9)


def test_rotation_is_bounded_by_max_angle():
    # the rotation of the quadrilateral relative to the image axes stays within max_angle * d (+ the
    # shear of the random corner offsets, bounded here by a tiny difficulty split)
    angles = []
    for seed in range(50):
        _, corners, _ = sample_homography_corners((400, 400), (640, 480), np.random.default_rng(seed))
        top_edge = corners[2] - corners[1]  # (left, top) -> (right, top)
        angles.append(np.degrees(np.arctan2(top_edge[1], top_edge[0])))
    angles = np.abs(np.array(angles))
    assert angles.max() < 31.5 + 30  # corner offsets add shear, but nowhere near a flip
    assert (angles > 3).mean() > 0.3  # the rotation is used, not always the zero candidate


def test_determinism_and_no_global_state():
    a = sample_homography_corners((400, 300), (640, 480), np.random.default_rng(7))
    np.random.seed(123)  # global numpy state must not matter
    b = sample_homography_corners((400, 300), (640, 480), np.random.default_rng(7))
    c = sample_homography_corners((400, 300), (640, 480), np.random.default_rng(8))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[0], c[0])


def test_pair_homography_consistent_with_warps():
    img = _textured()
    before = img.copy()
    rng = np.random.default_rng(3)
    img0, img1, H01 = sample_homography_pair(img, rng, patch_shape=(320, 240), difficulty=0.5)
    np.testing.assert_array_equal(img, before)  # input untouched
    assert img0.shape == (240, 320, 3) and img0.dtype == np.float32
    # warping view 0 into view 1 with H_0to1 reproduces view 1 wherever both views see the image
    warped = cv2.warpPerspective(img0, H01, (320, 240))
    valid0 = cv2.warpPerspective(np.ones((240, 320), np.float32), H01, (320, 240), flags=cv2.INTER_NEAREST)
    # view 1's own valid area: source image footprint, eroded to skip border interpolation
    rng = np.random.default_rng(3)
    H0, _, _ = sample_homography_corners((400, 300), (320, 240), rng, difficulty=0.5)
    H1, _, _ = sample_homography_corners((400, 300), (320, 240), rng, difficulty=0.5)
    np.testing.assert_allclose(H01, (H1 @ np.linalg.inv(H0)) / (H1 @ np.linalg.inv(H0))[2, 2], rtol=1e-6, atol=1e-9)
    valid1 = cv2.warpPerspective(np.ones((300, 400), np.float32), H1, (320, 240), flags=cv2.INTER_NEAREST)
    mask = cv2.erode(((valid0 > 0) & (valid1 > 0)).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert mask.mean() > 0.2
    err = np.abs(warped - img1)[mask]
    assert np.median(err) < 0.01 and err.mean() < 0.02
    # and a wrong homography does not
    shifted = cv2.warpPerspective(img0, np.array([[1, 0, 4], [0, 1, 0], [0, 0, 1.0]]) @ H01, (320, 240))
    assert np.abs(shifted - img1)[mask].mean() > 3 * err.mean()


def test_pair_determinism():
    img = _textured()
    a = sample_homography_pair(img, np.random.default_rng(11), patch_shape=(64, 48))
    b = sample_homography_pair(img, np.random.default_rng(11), patch_shape=(64, 48))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_bad_inputs():
    rng = np.random.default_rng(0)
    with pytest.raises(TypeError):
        sample_homography_corners((400, 300), (640, 480), np.random.RandomState(0))
    with pytest.raises(ValueError):
        sample_homography_corners((400, 300), (640, 480), rng, difficulty=1.0)
    with pytest.raises(ValueError):
        sample_homography_corners((0, 300), (640, 480), rng)
    with pytest.raises(TypeError):
        sample_homography_pair(np.zeros((10, 10, 3), np.uint8), rng)
    with pytest.raises(ValueError):
        sample_homography_pair(np.zeros((10,), np.float32), rng)
    with pytest.raises(TypeError):
        sample_homography_pair(np.zeros((10, 10, 3), np.float32), rng, difficuly=0.3)
