"""Image loading (layer 2): paths, numpy arrays and tensors into one float tensor ``[C, H, W]``.

Every decoding problem becomes one :class:`ValueError` (or :class:`TypeError` for a wrong type)
that names the input; nothing is modified in place.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Tuple, Union

import numpy as np
import torch

ImageLike = Union[str, os.PathLike, np.ndarray, torch.Tensor]

MIN_SIDE = 16  # smaller images cannot hold a single LSD segment of the minimum length nor a feature cell


def _describe(src) -> str:
    if isinstance(src, (str, os.PathLike)):
        return f"'{src}'"
    return f"{type(src).__name__} of shape {tuple(getattr(src, 'shape', ()))}"


def _array_to_float(arr: np.ndarray, name: str) -> np.ndarray:
    """uint8 / uint16 / float / bool array [H, W] or [H, W, C] -> float32 [H, W, C] in [0, 1]."""
    if arr.dtype == np.uint8:
        out = arr.astype(np.float32) / 255.0
    elif arr.dtype == np.uint16:
        out = arr.astype(np.float32) / 65535.0
    elif arr.dtype == bool:
        out = arr.astype(np.float32)
    elif np.issubdtype(arr.dtype, np.floating):
        out = arr.astype(np.float32)
        if not np.isfinite(out).all():
            raise ValueError(f"image {name} contains NaN or infinite values")
        if out.size and (out.min() < 0.0 or out.max() > 1.0):
            if out.min() >= 0.0 and out.max() <= 255.0:
                out = out / 255.0  # float image in [0, 255]
            else:
                raise ValueError(f"float image {name} has values outside [0, 1] and [0, 255]")
    elif np.issubdtype(arr.dtype, np.integer):
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise ValueError(f"integer image {name} has values outside [0, 65535]")
        scale = 255.0 if (arr.size == 0 or arr.max() <= 255) else 65535.0
        out = arr.astype(np.float32) / scale
    else:
        raise TypeError(f"image {name} has unsupported dtype {arr.dtype}")
    if out.ndim == 2:
        out = out[:, :, None]
    return out


def _check_shape(hwc: Tuple[int, ...], name: str) -> None:
    if len(hwc) != 3:
        raise ValueError(f"image {name} must be HxW or HxWxC, got shape {hwc}")
    h, w, c = hwc
    if h == 0 or w == 0:
        raise ValueError(f"image {name} is empty (size {w}x{h})")
    if h < MIN_SIDE or w < MIN_SIDE:
        raise ValueError(f"image {name} is too small ({w}x{h}); both sides must be at least {MIN_SIDE} px")
    if c not in (1, 3, 4):
        raise ValueError(f"image {name} must have 1, 3 or 4 channels, got {c}")


def read_image_array(path: Union[str, os.PathLike]) -> np.ndarray:
    """Decode an image file to a numpy array ``[H, W]`` or ``[H, W, 3|4]`` in RGB(A) order, any bit depth."""
    import cv2

    p = Path(path)
    if not p.exists():
        raise ValueError(f"image file not found: '{p}'")
    if p.is_dir():
        raise ValueError(f"image path is a directory, not a file: '{p}'")
    if p.stat().st_size == 0:
        raise ValueError(f"image file is empty (0 bytes): '{p}'")
    try:
        data = np.fromfile(str(p), dtype=np.uint8)
    except OSError as exc:
        raise ValueError(f"cannot read image file '{p}': {exc.strerror or exc}") from None
    arr = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError(f"cannot decode image file '{p}' (not an image, or an unsupported format)")
    if arr.ndim == 3:
        if arr.shape[2] == 3:
            arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
        elif arr.shape[2] == 4:
            arr = cv2.cvtColor(arr, cv2.COLOR_BGRA2RGBA)
    return arr


def load_image(image: ImageLike, grayscale: bool = False) -> Tuple[torch.Tensor, Tuple[int, int]]:
    """Load an image into a float32 tensor ``[C, H, W]`` in ``[0, 1]``.

    Args:
        image: a path; a numpy array ``[H, W]`` / ``[H, W, C]`` (uint8, uint16 or float in [0, 1] or
            [0, 255]; RGB order); or a tensor ``[H, W]``, ``[C, H, W]`` or ``[1, C, H, W]``
            (float in [0, 1] or uint8). Alpha channels are dropped; 16-bit images are scaled by 65535.
        grayscale: convert to one channel (0.299 R + 0.587 G + 0.114 B).

    Returns:
        ``(tensor [C, H, W], (W, H))`` with ``C`` = 1 or 3 (1 when ``grayscale``). A tensor input
        keeps its device; the input is never modified.

    Raises:
        ValueError: missing, unreadable, empty, too small (< 16 px a side) or malformed images.
        TypeError: unsupported input type or dtype.
    """
    name = _describe(image)
    if isinstance(image, (str, os.PathLike)):
        hwc = _array_to_float(read_image_array(image), name)
        _check_shape(hwc.shape, name)
        t = torch.from_numpy(np.ascontiguousarray(hwc.transpose(2, 0, 1)))
    elif isinstance(image, np.ndarray):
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
        if t.dtype == torch.uint8:
            t = t.float() / 255.0
        elif t.is_floating_point():
            t = t.float()
            if not torch.isfinite(t).all():
                raise ValueError(f"image {name} contains NaN or infinite values")
            if t.numel() and (t.min() < 0 or t.max() > 1):
                raise ValueError(f"float image tensor {name} must have values in [0, 1]")
        else:
            raise TypeError(f"image tensor {name} has unsupported dtype {t.dtype}")
        _check_shape((t.shape[1], t.shape[2], t.shape[0]), name)
        t = t.clone()
    else:
        raise TypeError(f"image must be a path, numpy array or torch tensor, got {type(image).__name__}")
    if t.shape[0] == 4:
        t = t[:3]
    if grayscale and t.shape[0] == 3:
        w = torch.tensor([0.299, 0.587, 0.114], dtype=t.dtype, device=t.device)
        t = (t * w[:, None, None]).sum(0, keepdim=True)
    return t.contiguous(), (int(t.shape[2]), int(t.shape[1]))


def resize_image(image: torch.Tensor, max_side: int) -> Tuple[torch.Tensor, Tuple[float, float]]:
    """Resize ``[C, H, W]`` so that its longer side is at most ``max_side`` (antialiased bilinear).

    Returns ``(resized, (sx, sy))`` with ``s = new / old`` per axis ((1, 1) when no resize was
    needed). Pixel coordinates convert as ``x_old = (x_new + 0.5) / sx - 0.5`` (pixel centres at
    integers), see :func:`unscale_points`.
    """
    if max_side is None or max_side <= 0:
        return image, (1.0, 1.0)
    h, w = image.shape[-2:]
    scale = max_side / max(h, w)
    if scale >= 1.0:
        return image, (1.0, 1.0)
    nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
    out = torch.nn.functional.interpolate(image[None], size=(nh, nw), mode="bilinear", antialias=True, align_corners=False)[0]
    return out.clamp_(0, 1), (nw / w, nh / h)


def unscale_points(points: torch.Tensor, scale: Tuple[float, float]) -> torch.Tensor:
    """Map ``[..., 2]`` pixel coordinates of a resized image back to the original image."""
    if scale == (1.0, 1.0):
        return points
    s = torch.tensor(scale, dtype=points.dtype, device=points.device)
    return (points + 0.5) / s - 0.5


__all__ = ["load_image", "read_image_array", "resize_image", "unscale_points", "ImageLike", "MIN_SIDE"]
