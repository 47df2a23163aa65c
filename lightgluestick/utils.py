"""The official demo's helpers: :func:`numpy_image_to_torch` and :func:`batch_to_np`.

>>> gray = cv2.imread("a.jpg", 0)
>>> image = numpy_image_to_torch(gray)[None]     # [1, 1, H, W] float32 in [0, 1]
>>> pred = batch_to_np(pipeline({"view0": {"image": image}, "view1": {"image": image1}}))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

__all__ = ["numpy_image_to_torch", "batch_to_np", "map_tensor"]


def numpy_image_to_torch(image: np.ndarray) -> torch.Tensor:
    """An ``[H, W]`` (gray) or ``[H, W, C]`` numpy image as a ``[C, H, W]`` float32 tensor divided by 255
    (computed in float64 and then cast, as the official helper does: uint8 ``v`` gives ``float32(v / 255)``).

    Raises:
        TypeError: ``image`` is not a numpy array of numbers.
        ValueError: it has neither 2 nor 3 dimensions.
    """
    if not isinstance(image, np.ndarray):
        raise TypeError(f"numpy_image_to_torch takes a numpy array, got {type(image).__name__}")
    if not (np.issubdtype(image.dtype, np.number) or image.dtype == np.bool_):
        raise TypeError(f"numpy_image_to_torch takes a numeric image, got dtype {image.dtype}")
    if image.ndim == 3:
        chw = image.transpose(2, 0, 1)
    elif image.ndim == 2:
        chw = image[None]
    else:
        raise ValueError(f"not an image: shape {list(image.shape)} (expected [H, W] or [H, W, C])")
    return torch.tensor(chw / 255.0, dtype=torch.float32)


def map_tensor(data: Any, fn: Callable[[torch.Tensor], Any]) -> Any:
    """``fn`` applied to every tensor in nested dicts, lists and tuples (other values kept as they are);
    returns new containers, the input is not modified."""
    if isinstance(data, torch.Tensor):
        return fn(data)
    if isinstance(data, dict):
        return {k: map_tensor(v, fn) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        out = [map_tensor(v, fn) for v in data]
        return type(data)(out) if isinstance(data, list) else tuple(out)
    return data


def batch_to_np(batch: Any) -> Any:
    """The first batch element of every tensor in ``batch`` (nested dicts, lists, tuples) as a numpy
    array on the CPU: ``[1, N, 2]`` -> ``[N, 2]``. Other values are kept as they are."""
    def first(t: torch.Tensor) -> Any:
        if t.dim() == 0:
            raise ValueError("batch_to_np needs batched tensors; got a 0-d tensor")
        return t.detach().cpu().numpy()[0]

    return map_tensor(batch, first)
