"""Rotation search: exact quarter turns of coordinates, the search on the demo pair, validation."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from lightgluestick import Pipeline
from lightgluestick import rotation as rot
from lightgluestick.paths import DEMO_PAIR


@pytest.fixture(scope="module")
def pipe():
    return Pipeline(max_keypoints=256, max_lines=64, resize=384, device="cpu")


@pytest.fixture(scope="module")
def demo():
    return tuple(np.ascontiguousarray(cv2.imread(str(p))[:, :, ::-1]) for p in DEMO_PAIR)


@pytest.fixture(scope="module")
def upright(pipe, demo):
    return pipe.match(*demo)


@pytest.mark.parametrize("angle", [0, 90, 180, 270])
def test_turn_points_follows_np_rot90_exactly(angle):
    rng = np.random.default_rng(angle)
    img = rng.integers(0, 255, (7, 11, 3), dtype=np.uint8)  # H = 7, W = 11
    size = (11, 7)
    turned = np.rot90(img, angle // 90)
    assert turned.shape[1::-1] == rot.turned_size(size, angle)
    xy = np.stack(np.meshgrid(np.arange(11), np.arange(7)), -1).reshape(-1, 2).astype(np.float64)
    txy = rot.turn_points(xy, angle, size)
    ti = txy.astype(int)
    np.testing.assert_array_equal(turned[ti[:, 1], ti[:, 0]], img[xy[:, 1].astype(int), xy[:, 0].astype(int)])
    np.testing.assert_array_equal(rot.unturn_points(txy, angle, size), xy)
    # torch in, torch out, same numbers; the tensor turn equals np.rot90
    np.testing.assert_array_equal(rot.turn_points(torch.from_numpy(xy), angle, size).numpy(), txy)
    chw = torch.from_numpy(img).permute(2, 0, 1)
    np.testing.assert_array_equal(rot.turn_image(chw, angle).permute(1, 2, 0).numpy(), turned)
    np.testing.assert_array_equal(rot.turn_image(img, angle), turned)


def test_one_quarter_turn_is_y_then_w_minus_1_minus_x():
    np.testing.assert_array_equal(rot.turn_points(np.array([[2.5, 1.25]]), 90, (10, 4)), [[1.25, 6.5]])


@pytest.mark.parametrize("bad", [[], [45], [360], [-90], [0, 0], [90.0], [True], "diagonal", 90, [0, "90"]])
def test_bad_rotations_are_refused_before_any_work(pipe, monkeypatch, bad):
    def no_work(*a, **k):
        raise AssertionError("work started")

    monkeypatch.setattr(pipe.frontend, "load", no_work)
    with pytest.raises(ValueError):
        pipe.match("a.png", "b.png", rotations=bad)


def test_parse_rotations():
    assert rot.parse_rotations("all") == (0, 90, 180, 270)
    assert rot.parse_rotations("0, 180") == (0, 180)
    for bad in ("", "0,,90", "0,45", "90,90", "x"):
        with pytest.raises(ValueError):
            rot.parse_rotations(bad)


def test_no_rotations_is_one_pass_as_before(pipe, demo, upright):
    assert upright.rotation1 == 0 and upright.rotation_search == () and upright.rotation_rule is None
    assert "rotation_search" not in upright.timings_ms
    only0 = pipe.match(*demo, rotations=[0])
    np.testing.assert_array_equal(only0.point_matches, upright.point_matches)
    np.testing.assert_array_equal(only0.keypoints1, upright.keypoints1)
    np.testing.assert_array_equal(only0.line_matches, upright.line_matches)
    d = json.loads(upright.to_json())
    assert d["rotation1"] == 0 and d["rotation_search"] == {"rule": None, "turns": []}


@pytest.mark.parametrize("k", [1, 2, 3])
def test_turned_demo_pair_is_found_and_stays_in_the_given_pixels(pipe, demo, upright, k):
    im0, im1 = demo
    given = np.ascontiguousarray(np.rot90(im1, k))
    r = pipe.match(im0, given, rotations="all")
    assert r.rotation1 == (360 - 90 * k) % 360
    assert [t["rotation"] for t in r.rotation_search] == [0, 90, 180, 270]
    best = max(r.rotation_search, key=lambda t: t["score"])
    assert best["rotation"] == r.rotation1 and r.rotation_rule == rot.DEFAULT_RULE
    size1 = (im1.shape[1], im1.shape[0])
    h, w = given.shape[:2]
    sx, sy = r.image_scales[1]
    assert r.image_sizes[1] == (w, h) and r.images[1].shape[:2] == (round(h * sy), round(w * sx))
    assert (r.keypoints1[:, 0].max() <= w - 1) and (r.keypoints1[:, 1].max() <= h - 1)
    # the same matches as the upright pair, in the pixels of the turned image as given
    assert len(r.point_matches) >= 0.9 * len(upright.point_matches)
    up = rot.unturn_points(r.keypoints1, 90 * k, size1)
    a = np.concatenate([r.keypoints0[r.point_matches[:, 0]], up[r.point_matches[:, 1]]], 1)
    b = np.concatenate([upright.keypoints0[upright.point_matches[:, 0]], upright.keypoints1[upright.point_matches[:, 1]]], 1)
    d = np.abs(a[:, None] - b[None]).max(-1).min(1)
    assert (d < 0.5).mean() > 0.9
    # RANSAC on the result as given: as many inliers as the upright pair gives
    _, info = r.estimate_homography(seed=0)
    _, info0 = upright.estimate_homography(seed=0)
    assert info["success"] and info["point_inliers"].sum() >= 0.8 * info0["point_inliers"].sum() > 30
    d = json.loads(r.to_json())
    assert d["rotation1"] == r.rotation1 and len(d["rotation_search"]["turns"]) == 4
    assert d["image_size1"] == [w, h]


def test_upright_pair_stays_upright(pipe, demo, upright):
    r = pipe.match(*demo, rotations=(90, 0, 270, 180))
    assert r.rotation1 == 0
    np.testing.assert_array_equal(r.point_matches, upright.point_matches)


def test_given_segments_follow_the_turn(pipe, demo):
    im0, im1 = demo
    given = np.ascontiguousarray(np.rot90(im1, 1))
    segs = np.array([[[10.0, 20.0], [200.0, 40.0]], [[5.0, 600.0], [300.0, 900.0]]])
    r = pipe.match(im0, given, segments1=segs, rotations="all")
    np.testing.assert_allclose(r.lines1, segs, atol=1e-4)


def test_cli_match_rotations_summary_json_and_plots(demo, tmp_path, capsys):
    from lightgluestick.cli import main

    turned = tmp_path / "turned.png"
    cv2.imwrite(str(turned), np.ascontiguousarray(np.rot90(demo[1], 1))[:, :, ::-1])
    out_json = tmp_path / "m.json"
    rc = main(["match", str(DEMO_PAIR[0]), str(turned), "--rotations", "all", "--json", str(out_json),
               "--out", str(tmp_path / "plots"), "--max-keypoints", "256", "--max-lines", "64", "--resize", "384",
               "--device", "cpu"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "rotation1 270" in text
    d = json.loads(out_json.read_text())
    assert d["schema_version"] == 3 and d["rotation1"] == 270 and d["image_size1"] == [682, 1024]
    assert [t["rotation"] for t in d["rotation_search"]["turns"]] == [0, 90, 180, 270]
    xy = np.array(d["point_match_xy"])
    assert xy[:, 2].max() <= 681 and xy[:, 3].max() <= 1023  # image 1's pixels as given (portrait)
    for name in ("point_matches", "line_matches", "inliers"):
        assert (tmp_path / "plots" / f"{name}.png").is_file()


@pytest.mark.parametrize("bad", ["45", "0,0", "", "90,x", "360"])
def test_cli_bad_rotations_one_line_exit_2(bad, capsys):
    from lightgluestick.cli import main

    assert main(["match", str(DEMO_PAIR[0]), str(DEMO_PAIR[1]), "--rotations", bad, "--no-plots"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--rotations" in err


# ---- collections -----------------------------------------------------------------------------------------
def _views(data_dir, n):
    root = data_dir / "line_images" / "images"
    names = sorted(p.name for p in root.glob("*_entry-P10_*.jpg"))[:n]
    if len(names) < n:
        pytest.skip("entry-P10 images not found")
    return root, names


def _turned_collection(root, names, folder, turns):
    """``names`` of ``root`` into ``folder`` as PNGs, image ``i`` turned by ``turns.get(i, 0)`` degrees."""
    folder.mkdir()
    out = []
    for i, n in enumerate(names):
        img = cv2.imread(str(root / n))
        cv2.imwrite(str(folder / (n[:-4] + ".png")), np.ascontiguousarray(np.rot90(img, turns.get(i, 0) // 90)))
        out.append(n[:-4] + ".png")
    return out


def test_extract_records_each_images_turn_in_the_given_pixels(data_dir, tmp_path, capsys):
    import h5py

    from lightgluestick.cli import main

    root, names = _views(data_dir, 3)
    pngs = _turned_collection(root, names, tmp_path / "img", {1: 90, 2: 270})
    feats = tmp_path / "f.h5"
    opts = ["--max-keypoints", "256", "--max-lines", "64", "--device", "cpu", "--num-workers", "0"]
    assert main(["extract", "--images", str(tmp_path / "img"), "--out", str(feats), "--rotations", "all"] + opts) == 0
    with h5py.File(feats, "r") as f:
        cfg = json.loads(f.attrs["config"])
        assert cfg["rotations"] == [0, 90, 180, 270] and cfg["rotation_reference"] == pngs[0]
        turns = [int(f[n].attrs["rotation"]) for n in pngs]
        assert turns == [0, 270, 90]  # the turn that brings each image back upright
        for n in pngs:
            w, h = f[n]["image_size"][()]
            kp = f[n]["keypoints"][()]
            assert kp[:, 0].max() <= w - 1 and kp[:, 1].max() <= h - 1
        # the matcher's frame is the turned image's: portrait images seen landscape
        assert tuple(f[pngs[1]]["matcher_image_size"][()]) == tuple(f[pngs[0]]["matcher_image_size"][()])
    # match-pairs checks that the features carry the same search, else one line, exit 2
    assert main(["match-pairs", "--features", str(feats), "--pairs", "exhaustive", "--out", str(tmp_path / "m.h5"),
                 "--rotations", "0,90", "--device", "cpu"]) == 2
    assert "extract --rotations 0,90" in capsys.readouterr().err
    assert main(["match-pairs", "--features", str(feats), "--pairs", "exhaustive", "--out", str(tmp_path / "m.h5"),
                 "--rotations", "all", "--device", "cpu"]) == 0
    with h5py.File(tmp_path / "m.h5", "r") as f:
        groups = []
        f.visititems(lambda k, v: groups.append(k) if k.split("/")[-1] == "matches0" else None)
        counts = [int((f[g][()] > -1).sum()) for g in groups]
    assert len(counts) == 3 and min(counts) > 50, counts


@pytest.mark.slow
def test_reconstruct_with_a_third_of_the_images_turned(data_dir, tmp_path, capsys):
    """Six entry-P10 views, two of them turned: as many registered and the same reprojection error. One
    camera per image in both runs (by default images of one size share a camera, so turning two of them
    would also change the camera model COLMAP fits)."""
    from lightgluestick.cli import main

    root, names = _views(data_dir, 6)
    opts = ["--max-keypoints", "512", "--max-lines", "100", "--device", "cpu", "--num-workers", "0",
            "--camera-mode", "per_image"]
    summaries = {}
    for tag, turns, extra in (("upright", {}, []), ("turned", {1: 90, 4: 270}, ["--rotations", "all"])):
        _turned_collection(root, names, tmp_path / tag, turns)
        js = tmp_path / f"{tag}.json"
        assert main(["reconstruct", "--images", str(tmp_path / tag), "--out", str(tmp_path / f"rec_{tag}"),
                     "--summary-json", str(js)] + opts + extra) == 0
        summaries[tag] = json.loads(js.read_text())
    up, tu = summaries["upright"], summaries["turned"]
    print("upright", up["registered"], up["reprojection_error"], "turned", tu["registered"], tu["reprojection_error"])
    assert tu["registered"] == up["registered"] == 6
    assert abs(tu["reprojection_error"] - up["reprojection_error"]) <= 0.1 * up["reprojection_error"]


def test_one_turn_given_is_matched_without_a_search(pipe, demo, upright):
    given = np.ascontiguousarray(np.rot90(demo[1], 1))
    r = pipe.match(demo[0], given, rotations=[270])
    assert r.rotation1 == 270 and r.rotation_search == () and "rotation_search" not in r.timings_ms
    assert len(r.point_matches) >= 0.9 * len(upright.point_matches)


def test_strongest_keypoints_keeps_junctions_and_lines(pipe, demo):
    from lightgluestick.pipeline import strongest_keypoints

    wf = pipe.extract(demo[0])
    few = strongest_keypoints(wf, 32)
    j = wf.num_junctions
    assert few.num_nodes == j + 32 and few.num_lines == wf.num_lines
    np.testing.assert_array_equal(few.nodes[:j].numpy(), wf.nodes[:j].numpy())
    assert few.node_scores[j:].min() >= torch.topk(wf.node_scores[j:], 32).values.min()
    assert strongest_keypoints(wf, None) is wf
