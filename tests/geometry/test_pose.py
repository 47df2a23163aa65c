"""Homography -> relative pose on synthetic planes with known R, t; pose error formulas."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from lightgluestick.geometry import (
    estimate_homography,
    pose_from_homography,
    relative_pose_error,
    rotation_error,
    translation_angle_error,
)

K0 = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
K1 = np.array([[620.0, 0, 300], [0, 610, 250], [0, 0, 1]])


def _scene(rng, n_plane, d, R, t, n_pts=150, half_fov=0.5):
    """Points of the plane n^T X = d seen by camera 0 (rays within +-half_fov) and their projections."""
    n_plane = np.asarray(n_plane, float) / np.linalg.norm(n_plane)
    m = np.concatenate([rng.uniform(-half_fov, half_fov, (n_pts, 2)), np.ones((n_pts, 1))], 1)
    X0 = m * (d / (m @ n_plane))[:, None]
    X1 = X0 @ R.T + t
    assert (X0[:, 2] > 0).all() and (X1[:, 2] > 0).all()
    x0 = X0 @ K0.T
    x1 = X1 @ K1.T
    H = K1 @ (R + np.outer(t, n_plane) / d) @ np.linalg.inv(K0)
    return x0[:, :2] / x0[:, 2:], x1[:, :2] / x1[:, 2:], H / H[2, 2], n_plane


def _rot(rvec):
    return cv2.Rodrigues(np.asarray(rvec, float))[0]


def test_fronto_parallel_plane_tie_break_picks_truth():
    """Both physically valid candidates explain all points; the normal facing camera 0 wins."""
    rng = np.random.default_rng(0)
    R, t = _rot([0.05, -0.2, 0.03]), np.array([0.2, 0.0, 0.3])  # mostly forward motion: 2 candidates survive
    x0, x1, H, n = _scene(rng, [0.05, -0.1, 1.0], 4.0, R, t)
    Re, te, info = pose_from_homography(H, K0, K1, x0, x1)
    t_err, r_err = relative_pose_error(Re, te, R, t)
    assert t_err < 1e-5 and r_err < 1e-5
    assert np.dot(te, t) > 0 and math.isclose(np.linalg.norm(te), 1.0)
    np.testing.assert_allclose(info["normal"], n, atol=1e-6)
    assert info["num_solutions"] == 4 and info["ambiguous"]
    # the mirrored candidates (R, -t, -n) have no point in front
    assert sorted(info["num_in_front"])[:2] == [0, 0]


def test_cheirality_alone_decides_with_a_wide_field_of_view():
    rng = np.random.default_rng(1)
    R, t = _rot([0.1, 0.3, -0.05]), np.array([-0.4, 0.5, 0.9])
    x0, x1, H, n = _scene(rng, [0.3, 0.3, 0.9], 3.0, R, t, half_fov=0.9)
    Re, te, info = pose_from_homography(H, K0, K1, x0, x1)
    assert not info["ambiguous"]
    assert max(relative_pose_error(Re, te, R, t)) < 1e-5


def test_pose_through_ransac_with_noise_and_outliers():
    rng = np.random.default_rng(2)
    R, t = _rot([0.02, 0.15, 0.0]), np.array([0.6, -0.05, 0.1])
    x0, x1, _, _ = _scene(rng, [0.0, -0.15, 1.0], 5.0, R, t, n_pts=300)
    x1n = x1 + rng.normal(0, 0.5, x1.shape)
    x1n[:100] = rng.uniform([0, 0], [640, 480], (100, 2))
    He, info = estimate_homography(x0, x1n, seed=0)
    inl = info["point_inliers"]
    Re, te, pinfo = pose_from_homography(He, K0, K1, x0[inl], x1n[inl])
    t_err, r_err = relative_pose_error(Re, te, R, t)
    assert max(t_err, r_err) < 3.0


def test_pose_validation():
    with pytest.raises(ValueError):
        pose_from_homography(np.eye(3), K0, K1, np.zeros((0, 2)), np.zeros((0, 2)))
    with pytest.raises(ValueError):
        pose_from_homography(np.eye(2), K0, K1, np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError):
        pose_from_homography(np.eye(3), np.zeros((3, 3)), K1, np.zeros((3, 2)), np.zeros((3, 2)))


def test_relative_pose_error_hand_computed():
    R = _rot([0, 0, math.radians(10)])
    assert rotation_error(R, np.eye(3)) == pytest.approx(10.0)
    assert rotation_error(np.eye(3), np.eye(3)) == 0.0
    # 30 deg between directions, and the sign of t does not matter (min(e, 180 - e))
    t = np.array([1.0, 0, 0])
    t2 = np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0])
    assert translation_angle_error(t, t2) == pytest.approx(30.0)
    assert translation_angle_error(-t * 5, t2) == pytest.approx(30.0)
    assert translation_angle_error(np.zeros(3), t2) == math.inf
    te, re = relative_pose_error(torch.from_numpy(R), torch.from_numpy(t), np.eye(3), t2)
    assert te == pytest.approx(30.0) and re == pytest.approx(10.0)
    # batched
    te_b, re_b = relative_pose_error(np.stack([R, np.eye(3)]), np.stack([t, t2]), np.eye(3), t2)
    np.testing.assert_allclose(te_b, [30.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(re_b, [10.0, 0.0], atol=1e-6)
