"""The training sampler's ranges (zoom >= 6x, rotations +-180 deg), per-batch keypoint
budgets, and the recipes that inherit the CPU recipe."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from _train_helpers import SMALL

from lightgluestick_lab.gt import gt_point_matches_homography
from lightgluestick_lab.sampling import warp_points_np
from lightgluestick_lab.train.budget import apply_keypoint_budget, batch_budget, check_cache_budget
from lightgluestick_lab.train.config import HOMOGRAPHY_KINDS, load_config
from lightgluestick_lab.train.data import (
    SAMPLER_KINDS,
    HomographyPairs,
    pairs_options,
    sample_training_homographies,
    sampler_settings,
)

pytestmark = pytest.mark.usefixtures("_one_thread")


def _area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _similarity_of(H0, H1):
    """Scale and angle (deg) of the similarity H_0to1 = H1 H0^-1 (the zoom and rotation kinds are similarities)."""
    H = H1 @ np.linalg.inv(H0)
    H = H / H[2, 2]
    A = H[:2, :2]
    assert abs(H[2, 0]) < 1e-9 and abs(H[2, 1]) < 1e-9
    assert np.allclose(A[0, 0], A[1, 1], atol=1e-9 * abs(A).max()) and np.allclose(A[0, 1], -A[1, 0], atol=1e-9 * abs(A).max())
    return math.sqrt(abs(np.linalg.det(A))), math.degrees(math.atan2(A[1, 0], A[0, 0]))


def test_sampler_reaches_6x_zoom_both_ways_and_rotations_over_360_degrees():
    rng = np.random.default_rng(0)
    mix = {"perspective": 0.5, "zoom": 0.25, "rotation": 0.25}
    kinds, scales, angles = [], [], []
    for _ in range(600):
        H0, H1, kind, value = sample_training_homographies((640, 480), (320, 240), rng, mix)
        kinds.append(kind)
        if kind == "zoom":
            s, a = _similarity_of(H0, H1)
            assert s == pytest.approx(value, rel=1e-9) and abs(a) < 1e-6
            scales.append(s)
        elif kind == "rotation":
            s, a = _similarity_of(H0, H1)
            assert s == pytest.approx(1.0, abs=1e-9) and a == pytest.approx(value, abs=1e-6)
            angles.append(a)
        else:
            assert math.isnan(value)
    counts = {k: kinds.count(k) for k in SAMPLER_KINDS}
    assert 250 < counts["perspective"] < 350 and 110 < counts["zoom"] < 190 and 110 < counts["rotation"] < 190
    ratio = np.array([max(s, 1 / s) for s in scales])
    assert ratio.min() >= 2.0 - 1e-9 and ratio.max() <= 8.0 + 1e-9
    assert (ratio >= 6.0).sum() >= 10  # scale changes of at least 6x are drawn often
    assert sum(s > 1 for s in scales) > 30 and sum(s < 1 for s in scales) > 30  # zoom in and zoom out
    hist, _ = np.histogram(angles, bins=12, range=(-180, 180))
    assert hist.min() >= 3 and min(angles) < -165 and max(angles) > 165  # +-180 deg covered
    # the reference's warps alone: scale changes stay far below 6x (what item 2 adds)
    rng = np.random.default_rng(1)
    corners = np.array([[0, 0], [0, 239], [319, 239], [319, 0]], dtype=np.float64)
    ref = []
    for _ in range(200):
        H0, H1, _, _ = sample_training_homographies((640, 480), (320, 240), rng, {"perspective": 1.0})
        s = math.sqrt(_area(warp_points_np(corners, H1 @ np.linalg.inv(H0))) / _area(corners))  # mean linear scale
        ref.append(max(s, 1 / s))
    assert max(ref) < 4.0 and np.median(ref) < 1.5
    assert HOMOGRAPHY_KINDS == SAMPLER_KINDS
    with pytest.raises(ValueError, match="mix"):
        sample_training_homographies((640, 480), (320, 240), rng, {"shear": 1.0})
    with pytest.raises(ValueError, match="mix"):
        sample_training_homographies((640, 480), (320, 240), rng, {"zoom": 0.0})


def _folder(tmp_path, n=2, w=240, h=180):
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(n):
        rng = np.random.default_rng(i)
        img = cv2.resize(rng.uniform(0, 255, (h // 12, w // 12, 3)).astype(np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(d / f"{i}.png"), img)
    return d


def test_pairs_with_the_mixture_are_seeded_and_consistent_with_their_homography(tmp_path):
    d = _folder(tmp_path)
    cfg = load_config(None, {"train_cache": "x.h5", "patch_shape": [96, 72], "augment": False,
                             "homography_mix": {"zoom": 1.0}, "zoom_range": [6.0, 8.0]})
    opts = pairs_options(cfg)
    assert opts["mix"] == {"zoom": 1.0} and opts["zoom_range"] == (6.0, 8.0)
    ds = HomographyPairs(d, n_pairs=4, seed=2, **opts)
    again = HomographyPairs(d, n_pairs=4, seed=2, **opts)
    for k in range(4):
        a, b = ds[k], again[k]
        assert all(torch.equal(a[key], b[key]) for key in a)
        H = a["H_0to1"].double().numpy()
        s = math.sqrt(abs(np.linalg.det(H[:2, :2])))
        assert 6.0 - 1e-4 <= max(s, 1 / s) <= 8.0 + 1e-4
        # the zoomed-in view is the other view warped by H (or H^-1)
        src, dst = (a["image0"], a["image1"]) if s > 1 else (a["image1"], a["image0"])
        Hm = H if s > 1 else np.linalg.inv(H)
        warped = cv2.warpPerspective(src.permute(1, 2, 0).numpy(), Hm, (96, 72))
        err = np.abs(warped - dst.permute(1, 2, 0).numpy())[4:-4, 4:-4].mean()
        assert err < 0.03
    # the reference's sampler alone records no sampler entry, so its caches, which hold none, stay valid
    assert sampler_settings(load_config(None, {"train_cache": "x.h5"})) == {}
    assert pairs_options(load_config(None, {"train_cache": "x.h5"}))["mix"] is None
    assert sampler_settings(cfg)["homography_mix"] == {"zoom": 1.0}


def test_batch_budget_seeded_per_step_and_inside_the_range():
    b = [batch_budget(0, s, 512, 2048) for s in range(400)]
    assert b == [batch_budget(0, s, 512, 2048) for s in range(400)]
    assert min(b) >= 512 and max(b) <= 2048 and min(b) < 600 and max(b) > 1950
    assert len(set(b)) > 300
    assert b != [batch_budget(1, s, 512, 2048) for s in range(400)]
    assert batch_budget(3, 7, 100, 100) == 100
    with pytest.raises(ValueError):
        batch_budget(0, 0, 10, 5)


def _batch():
    """Two pairs of 2 + 6 and 1 + 4 real nodes (junctions first) in 9 slots, keypoints on a grid."""
    torch.manual_seed(0)
    B, N = 2, 9
    kp0 = torch.rand(B, N, 2) * 100
    H = torch.tensor([[1.0, 0.0, 3.0], [0.0, 1.0, -2.0], [0.0, 0.0, 1.0]]).expand(B, 3, 3).clone()
    kp1 = kp0 + torch.tensor([3.0, -2.0]) + 0.3 * torch.randn(B, N, 2)
    mask = torch.zeros(B, N, dtype=torch.bool)
    mask[0, :8] = True
    mask[1, :5] = True
    scores = torch.tensor([[0.9, 0.1, 0.5, 0.8, 0.3, 0.7, 0.6, 0.2, 0.0], [0.2, 0.4, 0.9, 0.1, 0.6, 0, 0, 0, 0]])
    desc = torch.randn(B, N, 4)
    batch = {"H_0to1": H}
    for i, kp in ((0, kp0), (1, kp1)):
        batch.update({f"keypoints{i}": kp * mask[..., None], f"keypoint_scores{i}": scores * mask,  # padding 0 as the cache's
                      f"descriptors{i}": desc.clone() * mask[..., None], f"keypoint_mask{i}": mask.clone(),
                      f"num_junctions{i}": torch.tensor([2, 1])})
    gt = gt_point_matches_homography(kp0, kp1, H, mask0=mask, mask1=mask)
    batch.update(gt_matches0=gt["matches0"], gt_matches1=gt["matches1"], gt_assignment=gt["assignment"])
    batch["lines_junc_idx0"] = torch.tensor([[[0, 1]], [[0, 0]]])
    return batch


def test_keypoint_budget_keeps_junctions_and_the_best_keypoints_in_order():
    batch = _batch()
    snapshot = {k: v.clone() for k, v in batch.items()}
    out = apply_keypoint_budget(batch, 3)
    assert all(torch.equal(batch[k], snapshot[k]) for k in batch)  # input untouched
    # pair 0: junctions rows 0, 1; keypoints rows 2..7 with scores .5 .8 .3 .7 .6 .2 -> best 3: rows 3, 5, 6
    # pair 1: junction row 0; keypoints rows 1..4 with scores .4 .9 .1 .6 -> rows 1, 2, 4
    rows = [[0, 1, 3, 5, 6], [0, 1, 2, 4]]
    assert out["keypoints0"].shape == (2, 5, 2) and out["descriptors1"].shape == (2, 5, 4)
    for b, r in enumerate(rows):
        k = len(r)
        assert out["keypoint_mask0"][b].tolist() == [True] * k + [False] * (5 - k)
        for i in (0, 1):
            assert torch.equal(out[f"keypoints{i}"][b, :k], batch[f"keypoints{i}"][b, r])
            assert torch.equal(out[f"descriptors{i}"][b, :k], batch[f"descriptors{i}"][b, r])
            assert torch.equal(out[f"keypoint_scores{i}"][b, :k], batch[f"keypoint_scores{i}"][b, r])
            assert torch.all(out[f"descriptors{i}"][b, k:] == 0)
    # labels recomputed on the kept nodes; lines (junction indices) untouched
    gt = gt_point_matches_homography(out["keypoints0"], out["keypoints1"], batch["H_0to1"],
                                     mask0=out["keypoint_mask0"], mask1=out["keypoint_mask1"])
    assert torch.equal(out["gt_matches0"], gt["matches0"]) and torch.equal(out["gt_assignment"], gt["assignment"])
    assert torch.all(out["gt_matches0"][~out["keypoint_mask0"]] == -2) and out["gt_assignment"].sum() > 3
    assert out["lines_junc_idx0"] is batch["lines_junc_idx0"]
    # a budget above every count keeps every node: the same batch (cut to the longest real prefix)
    full = apply_keypoint_budget(batch, 100)
    for key in ("keypoints0", "descriptors1", "keypoint_mask0", "gt_matches0", "gt_matches1"):
        assert torch.equal(full[key], batch[key][:, :8]), key
    with pytest.raises(ValueError, match="budget"):
        apply_keypoint_budget(batch, 0)
    with pytest.raises(KeyError, match="num_junctions"):
        apply_keypoint_budget({k: v for k, v in batch.items() if k != "num_junctions1"}, 3)


def test_budget_config_and_cache_checks():
    with pytest.raises(ValueError, match="max_keypoints=512"):
        load_config("cpu", {"max_keypoints_range": [256, 2048]})
    with pytest.raises(ValueError, match="max_keypoints_range"):
        load_config("cpu", {"max_keypoints_range": [600, 500]})

    class _Cache:
        path, config = "c.h5", {"max_keypoints": 512}

    check_cache_budget(_Cache(), 512)
    with pytest.raises(ValueError, match="holds 512 keypoints"):
        check_cache_budget(_Cache(), 2048)
    check_cache_budget(object(), 2048)  # no record: not checked


def test_variant_recipes_inherit_the_cpu_recipe(tmp_path):
    cpu, inf = load_config("cpu"), load_config("cpu_inference")
    assert inf.train_images == cpu.train_images and inf.batch_size == cpu.batch_size
    assert inf.max_keypoints == 2048 and inf.max_keypoints_range == [512, 2048] and inf.patch_shape == [1024, 768]
    assert inf.homography_mix["zoom"] > 0 and inf.homography_mix["rotation"] > 0 and inf.max_steps == 600
    frozen, distill, low = (load_config(f"variant_{v}") for v in ("frozen", "distill", "lowlr"))
    assert frozen.lr_scaling[0][0] == 0.0 and low.lr_scaling[0][0] == 0.1 and distill.distill_weight > 0
    assert len({frozen.output_dir, distill.output_dir, low.output_dir, inf.output_dir}) == 4
    for c in (frozen, distill, low):
        assert (c.max_keypoints_range, c.homography_mix, c.train_cache) == (inf.max_keypoints_range, inf.homography_mix, inf.train_cache)
    # the 640 px recipes: the same sampler, smaller patches and budgets, their own cache and run folders
    i640 = load_config("cpu_inference_640")
    assert i640.patch_shape == [640, 480] and i640.max_keypoints_range == [512, 1024] and i640.max_keypoints == 1024
    assert (i640.homography_mix, i640.zoom_range, i640.max_rotation) == (inf.homography_mix, inf.zoom_range, inf.max_rotation)
    assert i640.train_cache != inf.train_cache and i640.val_cache != inf.val_cache
    f640, d640 = load_config("variant_frozen_640"), load_config("variant_distill_640")
    assert f640.lr_scaling == frozen.lr_scaling and d640.distill_weight == distill.distill_weight
    assert (f640.train_cache, d640.train_cache) == (i640.train_cache, i640.train_cache)
    assert len({f640.output_dir, d640.output_dir, i640.output_dir, frozen.output_dir, distill.output_dir}) == 5
    # base chains and cycles; a recipe's own keys win over its base's
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text("base: b.yaml\nepochs: 7\n")
    b.write_text("base: cpu\nepochs: 2\nbatch_size: 2\n")
    c = load_config(a)
    assert c.epochs == 7 and c.batch_size == 2 and c.train_images == cpu.train_images
    b.write_text("base: a.yaml\n")
    with pytest.raises(ValueError, match="cycle"):
        load_config(a)


def test_export_with_the_mixture_then_train_with_budgets(tiny, tmp_path):
    from lightgluestick_lab.train.dataset import CachedPairs
    from lightgluestick_lab.train.examples import collate
    from lightgluestick_lab.train.export import export_split
    from lightgluestick_lab.train.loop import Trainer

    over = dict(train_images=str(tiny["imgs"]), train_cache=str(tmp_path / "mix.h5"), n_train_pairs=2,
                homography_mix={"zoom": 0.5, "rotation": 0.5}, init="none", n_layers=2, batch_size=2,
                max_keypoints_range=[8, 24], output_dir=str(tmp_path / "run"), **SMALL)
    cfg = load_config(None, over)
    export_split(cfg, "train", progress=False)
    ds = CachedPairs(cfg.train_cache)
    assert ds.config["homography_mix"] == {"zoom": 0.5, "rotation": 0.5} and ds.config["max_keypoints"] == 64
    tr = Trainer(cfg)
    batch = collate([ds[0], ds[1]])
    info = tr.train_step(batch)
    assert math.isfinite(info["total"])
    with pytest.raises(ValueError, match="holds 64 keypoints"):
        Trainer(load_config(None, {**over, "max_keypoints": 128, "max_keypoints_range": [8, 128]}))
