"""Image loading: paths, numpy arrays and tensors into one float tensor ``[C, H, W]``; every problem is one
ValueError (TypeError: a wrong type) naming the input; nothing is modified in place."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import torch

ImageLike = str | os.PathLike | np.ndarray | torch.Tensor

MIN_SIDE = 16  # smaller images cannot hold a single LSD segment of the minimum length nor a feature cell


def _describe(src) -> str:
    if isinstance(src, (str, os.PathLike)):
        return f"'{src}'"
    return f"{type(src).__name__} of shape {tuple(getattr(src, 'shape', ()))}"


#: Float images may overshoot [0, 1] by this much (bicubic resampling, rounding) and are clipped;
#: further out is an error, never a silent rescale.
FLOAT_TOLERANCE = 0.02

#: Images larger than this (width x height, read from the file header before decoding) are refused:
#: decoding alone takes 4 bytes a pixel per channel (a 389 KB PNG can decode to 20000x20000).
MAX_DECODE_PIXELS = 120_000_000

_INT_TENSOR_DTYPES = tuple(getattr(torch, n) for n in ("uint8", "int8", "int16", "int32", "int64", "uint16")
                           if hasattr(torch, n))  # torch.uint16 from torch 2.3


def _float_to_unit(x, name: str, lo, hi):
    """The one rule for float images: in [0, 1], clipped within FLOAT_TOLERANCE of it, else a ValueError."""
    if lo < -FLOAT_TOLERANCE or hi > 1.0 + FLOAT_TOLERANCE:
        raise ValueError(
            f"float image {name} has values in [{float(lo):.4g}, {float(hi):.4g}]; float images must be in "
            f"[0, 1] (up to {FLOAT_TOLERANCE} outside is clipped): divide 8-bit data by 255, 16-bit by 65535"
        )
    return x.clip(0.0, 1.0) if (lo < 0 or hi > 1) else x


def _integer_scale(dtype, name: str, lo: int, hi: int) -> float:
    """The one rule for integer images, the divisor: the dtype's max (negative values: ValueError; a warning
    when they use under 1/16 of the range, e.g. 8-bit data in a uint16 array: it comes out dark)."""
    import warnings

    info = np.iinfo(dtype)
    if lo < 0:
        raise ValueError(f"integer image {name} has negative values (min {lo}); intensities must be >= 0")
    if hi < (int(info.max) + 1) / 16 and hi > 0:
        warnings.warn(
            f"image {name}: {np.dtype(dtype).name} values use under 1/16 of the dtype's range (max {hi} of "
            f"{info.max}); it is scaled by {info.max} and comes out dark. If it holds 8-bit data, pass it as uint8",
            stacklevel=4,
        )
    return float(info.max)


def _array_to_float(arr: np.ndarray, name: str) -> np.ndarray:
    """bool / integer / float array [H, W] or [H, W, C] -> float32 [H, W, C] in [0, 1] (rules above)."""
    if arr.dtype == bool:
        out = arr.astype(np.float32)
    elif np.issubdtype(arr.dtype, np.floating):
        out = arr.astype(np.float32)
        if not np.isfinite(out).all():
            raise ValueError(f"image {name} contains NaN or infinite values")
        if out.size:
            out = _float_to_unit(out, name, out.min(), out.max())
    elif np.issubdtype(arr.dtype, np.integer):
        out = arr.astype(np.float32)
        if arr.size:
            out /= _integer_scale(arr.dtype, name, int(arr.min()), int(arr.max()))
    else:
        raise TypeError(f"image {name} has unsupported dtype {arr.dtype}")
    if out.ndim == 2:
        out = out[:, :, None]
    return out


def _check_shape(hwc: tuple[int, ...], name: str, layout: str = "HxWxC") -> None:
    """``hwc`` = (H, W, C) as read under ``layout`` (the layout the input type implies)."""
    if len(hwc) != 3:
        raise ValueError(f"image {name} must be HxW or {layout}, got shape {hwc}")
    h, w, c = hwc
    given = (h, w, c) if layout == "HxWxC" else (c, h, w)
    if c not in (1, 3, 4) and (given[0] if layout == "HxWxC" else given[-1]) in (1, 3, 4):
        what, fix = (("numpy arrays", "CxHxW: pass array.transpose(1, 2, 0)") if layout == "HxWxC" else
                     ("tensors", "HxWxC: pass tensor.permute(2, 0, 1)"))
        order = "channels last" if layout == "HxWxC" else "channels first"
        raise ValueError(f"image {name}: {what} are read as {layout} ({order}); shape {given} looks like {fix}")
    if h == 0 or w == 0:
        raise ValueError(f"image {name} is empty (size {w}x{h}, read as {layout})")
    if h < MIN_SIDE or w < MIN_SIDE:
        raise ValueError(f"image {name} is too small ({w}x{h} as width x height, read as {layout}); "
                         f"both sides must be at least {MIN_SIDE} px")
    if c not in (1, 3, 4):
        raise ValueError(f"image {name} must have 1, 3 or 4 channels, got {c} (read as {layout})")


#: the leading bytes of each image format we decode (OpenCV decodes them; :func:`image_size_from_header`
#: reads their size first): ``(name, test of the first bytes)``
_FORMATS = (
    ("JPEG", lambda b: b.startswith(b"\xff\xd8\xff")),
    ("PNG", lambda b: b.startswith(b"\x89PNG\r\n\x1a\n")),
    ("TIFF", lambda b: b[:4] in (b"II*\x00", b"MM\x00*")),
    ("BMP", lambda b: b.startswith(b"BM")),
    ("WebP", lambda b: b[:4] == b"RIFF" and b[8:12] == b"WEBP"),
    ("JPEG 2000", lambda b: b.startswith(b"\x00\x00\x00\x0cjP  \r\n\x87\n") or b.startswith(b"\xffO\xffQ")),
    ("PNM", lambda b: len(b) > 2 and b[:1] == b"P" and b[1:2] in b"123456" and b[2:3].isspace()),
    ("PFM", lambda b: b[:2] in (b"PF", b"Pf") and b[2:3].isspace()),
    ("Radiance HDR", lambda b: b.startswith(b"#?RADIANCE") or b.startswith(b"#?RGBE")),
    ("Sun raster", lambda b: b.startswith(b"\x59\xa6\x6a\x95")),
)
#: bytes a file may hold per pixel of its header's size (4 channels of 16 bits, uncompressed) plus
#: 64 MiB of metadata: a larger file is refused before it is read
_BYTES_PER_PIXEL = 8
_SLACK_BYTES = 64 << 20

_PIL_LOCK = threading.Lock()


def image_format(head: bytes) -> str | None:
    """The format we decode whose signature starts ``head`` (a file's first bytes), or None."""
    for name, test in _FORMATS:
        if test(head):
            return name
    return None


def _tokens(fh, count: int, limit: int = 4096) -> list:
    """The first ``count`` whitespace-separated header tokens of a PNM / PFM file (``#`` comments skipped)."""
    out, word, comment = [], b"", False
    for _ in range(limit):
        c = fh.read(1)
        if not c:
            break
        if comment:
            comment = c not in b"\r\n"
            continue
        if c == b"#" and not word:
            comment = True
        elif c.isspace():
            if word:
                out.append(word)
                word = b""
                if len(out) == count:
                    break
        else:
            word += c
    return out


def _own_header_size(path: Path, fmt: str) -> tuple[int, int] | None:
    """``(W, H)`` of the formats Pillow does not read, from their headers; None when unreadable."""
    import re

    with open(path, "rb") as fh:
        if fmt == "PFM":
            t = _tokens(fh, 3)
            if len(t) == 3 and t[1].isdigit() and t[2].isdigit():
                return int(t[1]), int(t[2])
            return None
        if fmt == "Sun raster":
            head = fh.read(12)
            if len(head) < 12:
                return None
            return int.from_bytes(head[4:8], "big"), int.from_bytes(head[8:12], "big")
        if fmt == "Radiance HDR":  # text lines up to an empty one, then e.g. "-Y 480 +X 640"
            for _ in range(256):
                line = fh.readline(4096)
                if not line:
                    return None
                if line.strip() == b"":
                    m = re.match(rb"\s*([-+])([XY])\s+(\d+)\s+([-+])([XY])\s+(\d+)", fh.readline(256))
                    if not m or m.group(2) == m.group(5):
                        return None
                    sizes = {m.group(2): int(m.group(3)), m.group(5): int(m.group(6))}
                    return sizes[b"X"], sizes[b"Y"]
            return None
    return None


def image_size_from_header(path: str | os.PathLike) -> tuple[int, int] | None:
    """``(W, H)`` from the file header, undecoded (Pillow, its bomb check off: ``max_pixels`` decides; our own
    reading for Radiance HDR, PFM and Sun raster); None for another format or an unreadable header."""
    p = Path(path)
    with open(p, "rb") as fh:
        fmt = image_format(fh.read(64))
    if fmt is None:
        return None
    if fmt in ("PFM", "Sun raster", "Radiance HDR"):
        return _own_header_size(p, fmt)
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - matplotlib depends on Pillow
        return None
    import warnings

    with _PIL_LOCK, warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
        try:
            with Image.open(str(p)) as im:
                return int(im.size[0]), int(im.size[1])
        except Exception:  # noqa: BLE001 - a header Pillow cannot read
            return None
        finally:
            Image.MAX_IMAGE_PIXELS = limit


def _checked_file(p: Path, max_pixels: int | None) -> tuple[str, tuple[int, int] | None]:
    """The checks before reading ``p``: ``(format, (W, H) or None where max_pixels is None)``; else ValueError."""
    if not p.exists():
        raise ValueError(f"image file not found: '{p}'")
    if p.is_dir():
        raise ValueError(f"image path is a directory, not a file: '{p}'")
    try:
        nbytes = p.stat().st_size
        with open(p, "rb") as fh:
            head = fh.read(64)
    except OSError as exc:
        raise ValueError(f"cannot read image file '{p}': {exc.strerror or exc}") from None
    if nbytes == 0:
        raise ValueError(f"image file is empty (0 bytes): '{p}'")
    fmt = image_format(head)
    if fmt is None:
        raise ValueError(f"cannot decode image file '{p}': its first bytes are not those of an image format "
                         f"we decode ({', '.join(n for n, _ in _FORMATS)})")
    size = None
    if max_pixels is not None:
        most = max_pixels * _BYTES_PER_PIXEL + _SLACK_BYTES
        if nbytes > most:
            raise ValueError(f"image file '{p}' is {nbytes / 2**20:.0f} MiB, more than a {fmt} file of the decoding "
                             f"limit of {max_pixels / 1e6:.0f} MP can hold ({most / 2**20:.0f} MiB): refused before "
                             f"reading it (max_pixels=None lifts the limit)")
        size = image_size_from_header(p)
        if size is None:
            raise ValueError(f"cannot decode image file '{p}': it starts like a {fmt} file but its header does not "
                             f"give the image size (damaged or truncated?); the size is checked before decoding")
        if size[0] * size[1] > max_pixels:
            raise ValueError(
                f"image file '{p}' is {size[0]}x{size[1]} ({size[0] * size[1] / 1e6:.0f} MP), over the decoding "
                f"limit of {max_pixels / 1e6:.0f} MP (max_pixels; decoding needs the full image in memory "
                "before any resize). Downscale the file, or pass max_pixels=None if you have the memory"
            )
    return fmt, size


def check_image_file(path: str | os.PathLike, max_pixels: int | None = MAX_DECODE_PIXELS) -> tuple[int, int]:
    """The header's ``(W, H)`` (EXIF orientation not applied) of an image file that passes, undecoded, the
    checks of :func:`read_image_array` and has ``MIN_SIDE`` px a side; else a ValueError naming the file."""
    p = Path(path)
    fmt, size = _checked_file(p, max_pixels)
    if size is None:
        size = image_size_from_header(p)
    if size is None:
        raise ValueError(f"cannot decode image file '{p}': it starts like a {fmt} file but its header does not "
                         f"give the image size (damaged or truncated?)")
    _check_shape((size[1], size[0], 1), _describe(str(p)))
    return size


def read_image_array(path: str | os.PathLike, max_pixels: int | None = MAX_DECODE_PIXELS,
                     exif: bool = True) -> np.ndarray:
    """Decode an image file to a numpy array ``[H, W]``, ``[H, W, 3]`` (RGB) or ``[H, W, 4]``, any bit depth.

    Before reading: its first bytes must be those of a format we decode (:func:`image_format`), and unless
    ``max_pixels`` is None its header's size at most ``max_pixels`` and the file at most 8 bytes a pixel of
    that (plus 64 MiB). ``exif``: apply the EXIF orientation (False: the sensor's)."""
    import cv2

    p = Path(path)
    fmt = _checked_file(p, max_pixels)[0]
    try:
        data = np.fromfile(str(p), dtype=np.uint8)
    except OSError as exc:
        raise ValueError(f"cannot read image file '{p}': {exc.strerror or exc}") from None
    flags = cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH
    if not exif:
        flags |= cv2.IMREAD_IGNORE_ORIENTATION
    arr = cv2.imdecode(data, flags)
    if arr is None:
        raise ValueError(f"cannot decode image file '{p}' ({fmt}: damaged, or a variant OpenCV does not decode)")
    if arr.ndim == 3:
        if arr.shape[2] == 3:
            arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
        elif arr.shape[2] == 4:
            arr = cv2.cvtColor(arr, cv2.COLOR_BGRA2RGBA)
    return arr


def load_image(image: ImageLike, grayscale: bool = False, max_pixels: int | None = MAX_DECODE_PIXELS,
               exif: bool = True) -> tuple[torch.Tensor, tuple[int, int]]:
    """Load an image into a float32 tensor ``[C, H, W]`` in ``[0, 1]``.

    Args:
        image: a path; a numpy array ``[H, W]`` / ``[H, W, C]`` (RGB); or a tensor ``[H, W]``, ``[C, H, W]``
            or ``[1, C, H, W]``; alpha is dropped. **Floats** must be in [0, 1] (up to ``FLOAT_TOLERANCE``
            outside is clipped); **integers** are divided by their dtype's max (uint8 / 255, uint16 / 65535,
            ...; a warning under 1/16 of it; negative: an error); bool is 0 / 1.
        grayscale: convert to one channel (0.299 R + 0.587 G + 0.114 B).
        max_pixels: refuse files whose header says more pixels, before decoding (None: no limit).
        exif: files only: apply the EXIF orientation (default); False keeps the sensor orientation.

    Returns:
        ``(tensor [C, H, W], (W, H))`` with ``C`` = 1 or 3 (1 when ``grayscale``). A tensor input
        keeps its device; the input is never modified.

    Raises:
        ValueError: missing, unreadable, empty, too small (< 16 px a side) or malformed images.
        TypeError: unsupported input type or dtype.
    """
    name = _describe(image)
    if isinstance(image, (str, os.PathLike, np.ndarray)):
        if not isinstance(image, np.ndarray):
            image = read_image_array(image, max_pixels=max_pixels, exif=exif)
        hwc = _array_to_float(image, name)
        _check_shape(hwc.shape, name)
        t = torch.from_numpy(np.ascontiguousarray(hwc.transpose(2, 0, 1)))
    elif isinstance(image, torch.Tensor):
        t = image.detach()
        if t.ndim == 4:
            if t.shape[0] != 1:
                raise ValueError(f"image tensor must hold one image, got batch of {t.shape[0]}")
            t = t[0]
        if t.ndim == 2:
            t = t[None]
        if t.ndim != 3:
            raise ValueError(f"image tensor must be [H, W], [C, H, W] or [1, C, H, W], got {tuple(image.shape)}")
        if t.dtype == torch.bool:
            t = t.float()
        elif t.is_floating_point():
            t = t.float()
            if not torch.isfinite(t).all():
                raise ValueError(f"image {name} contains NaN or infinite values")
            if t.numel():
                t = _float_to_unit(t, name, float(t.min()), float(t.max()))
        elif t.dtype in _INT_TENSOR_DTYPES:
            npdt = np.dtype(str(t.dtype).replace("torch.", ""))
            t = t.float() / _integer_scale(npdt, name, int(t.min()), int(t.max())) if t.numel() else t.float()
        else:
            raise TypeError(f"image tensor {name} has unsupported dtype {t.dtype}")
        _check_shape((t.shape[1], t.shape[2], t.shape[0]), name, layout="CxHxW")
        t = t.clone()
    else:
        raise TypeError(f"image must be a path, numpy array or torch tensor, got {type(image).__name__}")
    if t.shape[0] == 4:
        t = t[:3]
    if grayscale and t.shape[0] == 3:
        w = torch.tensor([0.299, 0.587, 0.114], dtype=t.dtype, device=t.device)
        t = (t * w[:, None, None]).sum(0, keepdim=True)
    return t.contiguous(), (int(t.shape[2]), int(t.shape[1]))


def resize_image(image: torch.Tensor, max_side: int) -> tuple[torch.Tensor, tuple[float, float]]:
    """``[C, H, W]`` with its longer side at most ``max_side`` (antialiased bilinear) and ``(sx, sy)``, ``new /
    old`` per axis: ``x_old = (x_new + 0.5) / sx - 0.5`` (pixel centres at integers, :func:`unscale_points`)."""
    if max_side is None or max_side <= 0:
        return image, (1.0, 1.0)
    h, w = image.shape[-2:]
    scale = max_side / max(h, w)
    if scale >= 1.0:
        return image, (1.0, 1.0)
    nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
    out = torch.nn.functional.interpolate(image[None], size=(nh, nw), mode="bilinear", antialias=True, align_corners=False)[0]
    return out.clamp_(0, 1), (nw / w, nh / h)


def unscale_points(points: torch.Tensor, scale: tuple[float, float]) -> torch.Tensor:
    """Map ``[..., 2]`` pixel coordinates of a resized image back to the original image."""
    if scale == (1.0, 1.0):
        return points
    s = torch.tensor(scale, dtype=points.dtype, device=points.device)
    return (points + 0.5) / s - 0.5


__all__ = ["load_image", "read_image_array", "check_image_file", "image_size_from_header", "image_format", "FLOAT_TOLERANCE",
           "MAX_DECODE_PIXELS", "resize_image", "unscale_points", "ImageLike", "MIN_SIDE"]
