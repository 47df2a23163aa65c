"""Line detection: input handling, coordinate conversion, ranking rule, OpenCV and pytlsd back-ends."""

from __future__ import annotations

import importlib.util
import sys

import cv2
import numpy as np
import pytest
import torch
from _cli_run import main_err

from lightgluestick.lines import LineDetector, detect_lines, lines_from_segments
from lightgluestick.lines.lsd import clip_segments, lsd_input_uint8, rank_segments, to_gray_float

HAS_PYTLSD = importlib.util.find_spec("pytlsd") is not None
needs_pytlsd = pytest.mark.skipif(not HAS_PYTLSD, reason="pytlsd (optional extra, AGPL inside) is not installed")


def step_image(k: int, h: int = 120, w: int = 160) -> np.ndarray:
    """Dark image with a bright block of rows 20..99 from column k on: a vertical step edge whose
    true position in the package convention (pixel centres at integers) is x = k - 0.5."""
    img = np.full((h, w), 30, np.uint8)
    img[20:100, k:] = 220
    return img


def vertical_edge_x(lines, k):
    seg = lines.segments.numpy()
    vert = np.abs(seg[:, 1, 1] - seg[:, 0, 1]) > 30
    xs = seg[vert][..., 0].mean(1)
    near = xs[np.abs(xs - (k - 0.5)) < 3]
    assert len(near) == 1, f"expected one vertical segment near x={k - 0.5}, got {xs}"
    return float(near[0])


@pytest.mark.parametrize("scale", [0.8, 0.5])
@pytest.mark.parametrize("k", [60, 61])
@pytest.mark.parametrize("method", ["opencv", "pytlsd"])
def test_step_edge_position(method, k, scale):
    if method == "pytlsd" and not HAS_PYTLSD:
        pytest.skip("pytlsd is not installed")
    img = step_image(k)
    x = vertical_edge_x(detect_lines(img, method, min_length=30, scale=scale), k)
    assert abs(x - (k - 0.5)) < 0.12
    # transposed image: horizontal edge at y = k - 0.5 (the conversion holds on both axes)
    t = detect_lines(np.ascontiguousarray(img.T), method, min_length=30, scale=scale)
    t.segments = t.segments.flip(-1)  # back to the un-transposed axes
    assert abs(vertical_edge_x(t, k) - (k - 0.5)) < 0.12
    # the official frame is the package frame + 0.5 / scale
    x_off = vertical_edge_x(detect_lines(img, method, min_length=30, scale=scale, official_coordinates=True), k + 1)
    assert abs(x_off - x - 0.5 / scale) < 1e-4


@needs_pytlsd
def test_opencv_and_pytlsd_agree_after_conversion():
    img = step_image(60)
    a = detect_lines(img, "opencv", min_length=30)
    b = detect_lines(img, "pytlsd", min_length=30)
    # same segments, same direction (OpenCV's is reversed before conversion), within 0.2 px
    d = (a.segments[:, None] - b.segments[None]).norm(dim=-1).amax(-1)
    assert len(a) == len(b) and bool((d.amin(1) < 0.2).all())
    raw = LineDetector("opencv").detect_raw(img)
    assert raw.shape[1] == 5


def test_opencv_real_image(data_dir):
    path = data_dir / "oxford_affine" / "graf" / "img1.png"
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    h, w = gray.shape
    lines = detect_lines(gray)
    assert len(lines) == 250 and lines.image_size == (w, h)
    seg, sc = lines.segments, lines.scores
    assert seg.dtype == torch.float32 and sc.dtype == torch.float32
    assert bool((seg[..., 0] >= -0.5).all() and (seg[..., 0] <= w - 0.5).all())
    assert bool((seg[..., 1] >= -0.5).all() and (seg[..., 1] <= h - 0.5).all())
    assert bool((sc[:-1] >= sc[1:]).all())
    length = (seg[:, 1] - seg[:, 0]).norm(dim=-1)
    assert float(length.min()) >= 15.0 - 1e-4
    # pytlsd-like preset gives real precisions: not a pure length ranking
    raw = LineDetector().detect_raw(gray)
    assert len(np.unique(raw[:, 4])) > 1
    # the presets are what they claim to be
    np.testing.assert_array_equal(LineDetector(preset="opencv_default").detect_raw(gray)[:, :4],
                                  cv2.createLineSegmentDetector().detect(gray)[0].reshape(-1, 4))
    adv = cv2.createLineSegmentDetector(cv2.LSD_REFINE_ADV, 0.8, 0.6, 2.0, 22.5, 0.0, 0.0, 1024).detect(gray)
    np.testing.assert_array_equal(raw[:, :4], adv[0].reshape(-1, 4))
    np.testing.assert_array_equal(raw[:, 4], adv[2].reshape(-1).astype(np.float32))
    # OpenCV defaults: constant precision = ang_th / 180, so the rule ranks by length
    dflt = detect_lines(gray, preset="opencv_default", max_lines=None)
    assert len(dflt) > len(detect_lines(gray, max_lines=None))
    dl = (dflt.segments[:, 1] - dflt.segments[:, 0]).norm(dim=-1)
    assert bool((dl[:-1] >= dl[1:] - 1e-4).all())
    assert torch.allclose(dflt.scores, 0.125 * dl.sqrt(), rtol=1e-5)
    # same result for every gray input form (on a crop, to keep the test short)
    gray = np.ascontiguousarray(gray[:240, :320])
    crop = detect_lines(gray)
    assert len(crop) > 50
    t = torch.from_numpy(gray / 255.0).float()
    for img in (t, t[None], t[None, None], gray / 255.0, gray[..., None]):
        assert torch.equal(detect_lines(img).segments, crop.segments)
    # RGB: 0.299 R + 0.587 G + 0.114 B in float32, then truncation (as the official LSD), so a gray
    # image given as RGB may lose one level here and there; uint8 RGB and float RGB agree exactly
    rgb = np.repeat(gray[..., None], 3, axis=2)
    g_rgb = lsd_input_uint8(to_gray_float(rgb)[0]).astype(int)
    assert np.abs(g_rgb - gray).max() <= 1 and (g_rgb != gray).mean() < 0.5
    assert torch.equal(detect_lines(rgb).segments, detect_lines(torch.from_numpy(rgb / 255.0).float().permute(2, 0, 1)).segments)


def test_ranking_rule_and_ties():
    raw = np.array([
        [0, 0, 10, 0, 0.5],   # too short (10 < 15)
        [0, 0, 15, 0, 0.1],   # exactly 15: kept
        [0, 0, 0, 16, 0.125],  # score 0.5
        [5, 5, 5, 21, 0.125],  # same score 0.5: tie, kept after row 2 (stable)
        [0, 0, 30, 40, 0.03125],  # length 50
    ], np.float32)
    order, scores = rank_segments(raw, 15.0, None)
    assert order.tolist() == [2, 3, 1, 4]
    np.testing.assert_allclose(scores, [0.5, 0.5, 0.1 * np.sqrt(15), 0.03125 * np.sqrt(50)], rtol=1e-6)
    order, _ = rank_segments(raw, 15.0, 2)
    assert order.tolist() == [2, 3]
    assert rank_segments(np.zeros((0, 5), np.float32), 15.0, 250)[0].shape == (0,)


def test_clip_segments():
    segs = np.array([
        [[2, 3], [8, 6]],      # inside: unchanged
        [[-2, 5], [8, 5]],     # crosses x = 0 → (0, 5)
        [[5, -3], [5, 12]],    # crosses y = 0 and y = 9 (H = 10)
        [[-4, -4], [4, 4]],    # diagonal through the corner → (0, 0)
        [[-5, 2], [-1, 8]],    # outside
    ], np.float32)
    out, valid = clip_segments(segs, (10, 10))
    assert valid.tolist() == [True, True, True, True, False]
    assert np.array_equal(out[0], segs[0])
    np.testing.assert_allclose(out[1], [[0, 5], [8, 5]])
    np.testing.assert_allclose(out[2], [[5, 0], [5, 9]])
    np.testing.assert_allclose(out[3], [[0, 0], [4, 4]])


def test_empty_and_tiny_images():
    for shape in [(1, 1), (3, 5), (40, 40)]:
        lines = detect_lines(np.zeros(shape, np.uint8))
        assert len(lines) == 0 and lines.segments.shape == (0, 2, 2) and lines.scores.shape == (0,)
    assert len(detect_lines(step_image(60), max_lines=0)) == 0


def test_input_validation():
    with pytest.raises(ValueError, match="method"):
        detect_lines(np.zeros((8, 8), np.uint8), method="edlines")
    with pytest.raises(TypeError, match="unknown OpenCV"):
        detect_lines(np.zeros((8, 8), np.uint8), foo=1)
    with pytest.raises(ValueError, match="preset"):
        LineDetector(preset="nope")
    with pytest.raises(ValueError, match="scale"):
        LineDetector(scale=0.0)
    with pytest.raises(ValueError, match="max_lines"):
        LineDetector(max_lines=-1)
    with pytest.raises(TypeError, match="max_lines"):
        LineDetector(max_lines=2.5)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        detect_lines(np.full((8, 8), 255.0))
    with pytest.raises(TypeError, match="uint8"):
        detect_lines(torch.zeros(8, 8, dtype=torch.uint8))
    with pytest.raises(TypeError, match="dtype"):
        detect_lines(np.zeros((8, 8), np.int32))
    with pytest.raises(ValueError, match="shape"):
        detect_lines(np.zeros((8, 8, 4), np.uint8))
    with pytest.raises(ValueError, match="C in"):
        detect_lines(torch.zeros(2, 8, 8))
    with pytest.raises(ValueError, match="batch"):
        detect_lines(torch.zeros(2, 1, 8, 8))
    with pytest.raises(ValueError, match="empty"):
        detect_lines(np.zeros((0, 8), np.uint8))
    with pytest.raises(ValueError, match="NaN"):
        detect_lines(np.full((8, 8), np.nan, np.float32))
    with pytest.raises(TypeError, match="numpy"):
        detect_lines([[0, 1], [1, 0]])


def test_input_not_modified():
    img = step_image(60)
    rgb = np.repeat(img[..., None], 3, axis=2) / 255.0
    t = torch.from_numpy(rgb.copy()).permute(2, 0, 1).float()
    copies = (img.copy(), rgb.copy(), t.clone())
    detect_lines(img), detect_lines(rgb), detect_lines(t)
    assert np.array_equal(img, copies[0]) and np.array_equal(rgb, copies[1]) and torch.equal(t, copies[2])


def test_gray_conversion():
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 100, 150, 200
    gray, size, _ = to_gray_float(rgb)
    assert size == (4, 4)
    assert torch.allclose(gray, torch.full((4, 4), (0.299 * 100 + 0.587 * 150 + 0.114 * 200) / 255), atol=1e-6)


def test_lines_from_segments():
    segs = np.array([[[0, 0], [3, 4]], [[10, 10], [10, 19]]], np.float64)
    lines = lines_from_segments(segs, image_size=(20, 20))
    assert lines.segments.dtype == torch.float64 and lines.image_size == (20, 20)
    assert torch.allclose(lines.scores, torch.tensor([5.0, 9.0], dtype=torch.float64).sqrt())
    assert torch.equal(lines_from_segments(segs.reshape(2, 4)).segments, lines.segments)
    ints = lines_from_segments([[[0, 0], [3, 4]]], scores=[2])
    assert ints.segments.dtype == torch.float32 and ints.scores.tolist() == [2.0]
    t = torch.tensor(segs)
    out = lines_from_segments(t)
    out.segments += 1
    assert torch.equal(t, torch.tensor(segs))  # a copy
    assert len(lines_from_segments(np.zeros((0, 2, 2)))) == 0
    with pytest.raises(ValueError, match=r"\[N, 2, 2\]"):
        lines_from_segments(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="scores"):
        lines_from_segments(segs, scores=[1.0])
    with pytest.raises(ValueError, match="NaN"):
        lines_from_segments(np.full((1, 2, 2), np.nan))
    with pytest.raises(ValueError, match="outside"):
        lines_from_segments(segs, image_size=(12, 12))
    with pytest.raises(ValueError, match="image_size"):
        lines_from_segments(segs, image_size=(20,))
    with pytest.raises(TypeError):
        lines_from_segments("abc")


@needs_pytlsd
def test_pytlsd_option_validation():
    with pytest.raises(TypeError, match="unknown pytlsd"):
        LineDetector("pytlsd", refine="adv")


def test_pytlsd_missing_gives_install_hint(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pytlsd", None)  # makes `import pytlsd` raise ImportError
    with pytest.raises(ImportError, match=r"lightgluestick\[pytlsd\]"):
        LineDetector("pytlsd")
    assert len(detect_lines(step_image(60), "opencv")) > 0  # the default path does not need it


# ==== one OpenCV detector per thread; the pytlsd back-end asked for without pytlsd ============================

def test_line_detector_has_one_opencv_detector_per_thread():
    import pickle
    import threading

    from lightgluestick.lines import LineDetector

    det = LineDetector(max_lines=50)
    img = np.zeros((64, 64), np.uint8)
    img[16:48, 16:48] = 255
    det(img)
    mine = det._local.cv_detector
    seen = []
    t = threading.Thread(target=lambda: (det(img), seen.append(det._local.cv_detector)))
    t.start()
    t.join()
    assert seen and seen[0] is not mine
    again = pickle.loads(pickle.dumps(det))  # still picklable for worker processes
    np.testing.assert_array_equal(again(img).segments.numpy(), det(img).segments.numpy())


def test_lines_pytlsd_without_pytlsd_exit_2(monkeypatch, pair, capsys):
    monkeypatch.setitem(sys.modules, "pytlsd", None)
    code, err = main_err(["match", *pair, "--lines", "pytlsd", "--no-plots"], capsys)
    assert code == 2 and "pip install 'lightgluestick[pytlsd]'" in err and "internal error" not in err

# ==== end of the per-thread detector and pytlsd tests ==========================================================
