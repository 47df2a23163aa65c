"""Image loading: every input kind, every bad input gives one clear error, inputs untouched."""

import numpy as np
import pytest
import torch

cv2 = pytest.importorskip("cv2")

from lightgluestick.io import load_image, resize_image, unscale_points


def _write(tmp_path, name, arr):
    p = tmp_path / name
    assert cv2.imwrite(str(p), arr)
    return p


def test_rgb_file_is_rgb_order(tmp_path):
    bgr = np.zeros((20, 30, 3), np.uint8)
    bgr[..., 2] = 255  # red in OpenCV's BGR order
    t, size = load_image(_write(tmp_path, "r.png", bgr))
    assert size == (30, 20) and t.shape == (3, 20, 30) and t.dtype == torch.float32
    assert torch.allclose(t[0], torch.ones(20, 30)) and t[1:].abs().max() == 0


def test_16bit_png_is_scaled(tmp_path):
    arr = np.full((32, 32), 65535 // 2, np.uint16)
    t, _ = load_image(_write(tmp_path, "g16.png", arr))
    assert t.shape == (1, 32, 32)
    assert abs(float(t.mean()) - 0.5) < 1e-4


def test_rgba_drops_alpha(tmp_path):
    arr = np.zeros((20, 20, 4), np.uint8)
    arr[..., 1] = 128
    arr[..., 3] = 7
    t, _ = load_image(_write(tmp_path, "a.png", arr))
    assert t.shape == (3, 20, 20)
    assert torch.allclose(t[1], torch.full((20, 20), 128 / 255))


def test_grayscale_weights():
    arr = np.zeros((16, 16, 3), np.uint8)
    arr[..., 0] = 255
    t, _ = load_image(arr, grayscale=True)
    assert t.shape == (1, 16, 16) and torch.allclose(t, torch.full_like(t, 0.299))


@pytest.mark.parametrize("arr", [np.zeros((20, 20), np.uint8), np.zeros((20, 20), np.float64) + 0.5,
                                 np.zeros((20, 20, 3), np.float32) + 200.0])
def test_numpy_inputs(arr):
    before = arr.copy()
    t, size = load_image(arr)
    assert size == (20, 20) and float(t.max()) <= 1.0
    np.testing.assert_array_equal(arr, before)


def test_tensor_input_is_not_modified_and_copied():
    x = torch.rand(3, 20, 24)
    before = x.clone()
    t, size = load_image(x)
    t.mul_(0)
    assert torch.equal(x, before) and size == (24, 20)


def _put(path, data):
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("make,msg", [
    (lambda p: p / "missing.png", "not found"),
    (lambda p: p, "directory"),
    (lambda p: _put(p / "empty.png", b""), "empty"),
    (lambda p: _put(p / "text.png", b"hello"), "cannot decode"),
])
def test_bad_files(tmp_path, make, msg):
    with pytest.raises(ValueError, match=msg):
        load_image(make(tmp_path))


def test_one_pixel_image(tmp_path):
    with pytest.raises(ValueError, match="too small"):
        load_image(_write(tmp_path, "one.png", np.zeros((1, 1), np.uint8)))


@pytest.mark.parametrize("bad,exc", [
    (np.full((20, 20), np.nan, np.float32), ValueError),
    (np.zeros((20, 20, 2), np.uint8), ValueError),
    (torch.rand(2, 3, 20, 20), ValueError),
    (torch.rand(3, 20, 20) * 5, ValueError),
    (np.zeros((20, 20), np.complex64), TypeError),
    (12, TypeError),
])
def test_bad_arrays(bad, exc):
    with pytest.raises(exc):
        load_image(bad)


def test_resize_and_unscale_roundtrip():
    img = torch.rand(1, 100, 200)
    small, scale = resize_image(img, 50)
    assert small.shape == (1, 25, 50) and scale == (0.25, 0.25)
    # the centre of the first small pixel covers original pixels 0..3, whose centre is 1.5
    assert torch.allclose(unscale_points(torch.tensor([[0.0, 0.0]]), scale), torch.tensor([[1.5, 1.5]]))
    same, s = resize_image(img, 400)
    assert same is img and s == (1.0, 1.0)
