"""Image loading: every input kind, every bad input gives one clear error, inputs untouched."""

from pathlib import Path

import numpy as np
import pytest
import torch

cv2 = pytest.importorskip("cv2")

from lightgluestick.io import load_image, resize_image, unscale_points  # noqa: E402  (after importorskip)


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
                                 np.zeros((20, 20, 3), np.float32) + 0.25])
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


# ---- one documented rule for values --------------------------------------------------------------------

def _ramp(dtype=np.float32):
    return (np.arange(32 * 32, dtype=np.float64).reshape(32, 32) / (32 * 32 - 1)).astype(dtype)


@pytest.mark.parametrize("over", [1.0000001, 1.005, 1.02])
def test_float_slightly_over_one_is_clipped_not_divided(over):
    """A float image in [0, 1] with a bicubic overshoot stays at its scale: clipped, not divided by 255 (nothing to match)."""
    a = _ramp()
    a[0, 0] = over
    t, _ = load_image(a)
    assert float(t.max()) == 1.0
    np.testing.assert_allclose(t[0, 1:, :].numpy(), a[1:, :], atol=1e-7)
    tt, _ = load_image(torch.from_numpy(a)[None])
    assert torch.equal(tt, t)


@pytest.mark.parametrize("vals", [(0.0, 1.5), (0.0, 200.0), (-0.5, 0.5)])
def test_float_out_of_range_is_an_error_naming_the_rule(vals):
    a = _ramp() * (vals[1] - vals[0]) + vals[0]
    with pytest.raises(ValueError, match=r"float images must be in \[0, 1\].*divide 8-bit data by 255"):
        load_image(a)
    with pytest.raises(ValueError, match="float images must be in"):
        load_image(torch.from_numpy(a))


@pytest.mark.parametrize("dtype,scale", [(np.uint8, 255), (np.uint16, 65535), (np.int16, 32767), (np.int32, 2**31 - 1)])
def test_integers_scale_by_their_dtype_range(dtype, scale):
    info = np.iinfo(dtype)
    a = (_ramp(np.float64) * info.max).astype(dtype)
    t, _ = load_image(a)
    np.testing.assert_allclose(t[0].numpy(), a.astype(np.float64) / scale, rtol=1e-6)
    if dtype != np.uint16:  # the same rule for tensors
        tt, _ = load_image(torch.from_numpy(a))
        assert torch.allclose(tt, t)


@pytest.mark.parametrize("dtype", [np.uint16, np.int16, np.int32])
def test_8bit_values_in_a_wide_dtype_warn(dtype):
    """uint16 holding 8-bit values and int16/int32 with the same values follow the same rule: dtype
    range, and a warning that says why the image is dark (before: uint16 / 65535 but int16 / 255)."""
    a = (_ramp(np.float64) * 255).astype(dtype)
    with pytest.warns(UserWarning, match="under 1/16 of the dtype's range"):
        t, _ = load_image(a)
    assert abs(float(t.max()) - 255 / np.iinfo(dtype).max) < 1e-6


def test_negative_integers_are_an_error():
    with pytest.raises(ValueError, match="negative"):
        load_image(np.full((20, 20), -3, np.int16))


def test_chw_array_and_hwc_tensor_say_which_layout_was_assumed():
    with pytest.raises(ValueError, match=r"read as HxWxC.*looks like CxHxW.*transpose\(1, 2, 0\)"):
        load_image(np.zeros((3, 256, 320), np.uint8))
    with pytest.raises(ValueError, match=r"read as CxHxW.*looks like HxWxC.*permute\(2, 0, 1\)"):
        load_image(torch.zeros(256, 320, 3))


def test_pixel_limit_checked_from_the_header_before_decoding(tmp_path, monkeypatch):
    """A small PNG that decodes to a huge image is refused from its header: cv2 never decodes it."""
    import cv2

    import lightgluestick.io as lio

    p = tmp_path / "big.png"
    cv2.imwrite(str(p), np.zeros((3000, 4000), np.uint8))  # compresses to a few KB
    assert p.stat().st_size < 100_000
    calls = []
    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: calls.append(1))
    with pytest.raises(ValueError, match=r"4000x3000 \(12 MP\), over the decoding limit of 10 MP"):
        load_image(p, max_pixels=10_000_000)
    assert calls == []
    assert lio.image_size_from_header(p) == (4000, 3000)


def test_formats_pillow_does_not_size_are_sized_from_their_header_before_decoding(tmp_path, monkeypatch):
    import cv2

    import lightgluestick.io as lio

    hdr = _put(tmp_path / "huge.hdr", b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 11000 +X 11000\n" + b"\0" * 64)
    pfm = _put(tmp_path / "huge.pfm", b"PF\n11000 11000\n-1.0\n" + b"\0" * 64)
    assert lio.image_size_from_header(hdr) == (11000, 11000) and lio.image_size_from_header(pfm) == (11000, 11000)
    calls = []
    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: calls.append(1))
    for p in (hdr, pfm):
        with pytest.raises(ValueError, match=r"11000x11000 \(121 MP\), over the decoding limit of 120 MP"):
            load_image(p)
    with pytest.raises(ValueError, match="header does not give the image size"):
        load_image(_put(tmp_path / "cut.hdr", b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n"))
    assert calls == []
    small = tmp_path / "small.hdr"
    monkeypatch.undo()
    cv2.imwrite(str(small), np.full((20, 30, 3), 0.5, np.float32))
    assert load_image(small)[1] == (30, 20)


@pytest.mark.parametrize("head", [b"", b"\xff\xd8\xff\xe0"])
def test_a_huge_file_is_refused_by_its_first_bytes_and_size_before_reading(tmp_path, head, capsys):
    import time

    from lightgluestick.cli import main

    p = tmp_path / "huge.jpg"
    with open(p, "wb") as f:  # sparse: 3 GB that cost no disk
        f.write(head)
        f.truncate(3 << 30)
    t = time.perf_counter()
    with pytest.raises(ValueError, match="huge.jpg"):
        load_image(p)
    assert main(["match", str(p), str(p), "--no-plots"]) == 2
    assert time.perf_counter() - t < 1.0
    err = capsys.readouterr().err
    assert "huge.jpg" in err and ("first bytes" in err if not head else "MiB" in err)


def test_no_pillow_warning_between_its_limit_and_ours(tmp_path, monkeypatch):
    """Pillow warns from its own limit (89 MP by default); our max_pixels alone decides, in one message."""
    import warnings

    from PIL import Image

    p = _write(tmp_path, "w.png", np.zeros((300, 400), np.uint8))
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 100_000)  # 120 000 px: Pillow would warn (and 2x: refuse)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_image(p)[1] == (400, 300)
        with pytest.raises(ValueError, match="over the decoding limit"):
            load_image(p, max_pixels=100_000)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 50_000)
    assert load_image(p)[1] == (400, 300) and Image.MAX_IMAGE_PIXELS == 50_000  # Pillow's setting restored
# ==== the decode guard holds for the largest headers ====================================================
def _png_header(path: Path, w: int, h: int) -> Path:
    """A small PNG whose header says ``w x h`` (grey, 8 bit) with a few rows of data."""
    import struct
    import zlib

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    data = zlib.compress((b"\0" + b"\0" * w) * 4, 9)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", data) + chunk(b"IEND", b""))
    return path


def test_header_over_pillows_bomb_limit_is_refused_before_decoding(tmp_path, monkeypatch):
    import lightgluestick.io as lio

    p = _png_header(tmp_path / "huge.png", 15000, 15000)  # 225 MP: Pillow raises DecompressionBombError
    assert p.stat().st_size < 100_000

    def decoder_reached(*a, **k):
        raise AssertionError("the image was handed to the decoder")

    monkeypatch.setattr(cv2, "imdecode", decoder_reached)
    assert lio.image_size_from_header(p) == (15000, 15000)  # the header alone, whatever Pillow's limit
    with pytest.raises(ValueError, match=r"huge\.png.*225 MP.*over the decoding limit"):
        lio.load_image(p)
    # under the limit of Pillow but over ours (144 MP) is refused by our limit, as before
    q = _png_header(tmp_path / "big.png", 12000, 12000)
    assert lio.image_size_from_header(q) == (12000, 12000)
    with pytest.raises(ValueError, match="over the decoding limit"):
        lio.load_image(q)

# ==== end of the decode-guard test =============================================================================


def test_check_image_file_reads_the_header_only(tmp_path, monkeypatch):
    """check_image_file: the size from the header, the pre-decoding refusals, and no pixel decoded."""
    import cv2

    import lightgluestick.io as lio

    p = tmp_path / "a b.png"
    cv2.imwrite(str(p), np.zeros((40, 50), np.uint8))
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((4, 50), np.uint8))
    calls = []
    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: calls.append(1))
    assert lio.check_image_file(p) == (50, 40)
    with pytest.raises(ValueError, match="too small"):
        lio.check_image_file(tiny)
    with pytest.raises(ValueError, match="over the decoding limit"):
        lio.check_image_file(p, max_pixels=100)
    with pytest.raises(ValueError, match="not found"):
        lio.check_image_file(tmp_path / "missing.png")
    assert calls == []
