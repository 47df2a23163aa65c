"""The interface every point-feature extractor implements (imports types and weights only).

An :class:`Extractor` returns the :class:`~lightgluestick.types.Features` of one image, and optionally the
descriptors of extra points (the wireframe's junctions) from the same forward pass. Keypoints are ``(x, y)``
pixels, centre of the top-left pixel at ``(0, 0)``; the image covers ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
"""

from __future__ import annotations

import abc
import os
from pathlib import Path

import torch

from ..types import Features

PathLike = str | os.PathLike


class Extractor(torch.nn.Module, abc.ABC):
    """Detect and describe keypoints in one image; describe given points in the same pass.

    Subclasses set :attr:`descriptor_dim`, :attr:`name` and :attr:`min_size` and implement
    :meth:`_extract`. The extractors are frozen: their networks always stay in evaluation mode
    (``.train()`` does not switch them to training mode) and run under :func:`torch.no_grad`.

    Attributes:
        descriptor_dim: ``D``, the length of one descriptor.
        name: the factory name (``"aliked"``, ``"disk"``, ``"superpoint"``).
        min_size: the smallest accepted image side in pixels.
    """

    descriptor_dim: int = 0
    name: str = ""
    min_size: int = 1

    # ------------------------------------------------------------------ public API
    def extract(self, image: torch.Tensor,
                extra_points: torch.Tensor | None = None) -> tuple[Features, torch.Tensor | None]:
        """Detect and describe keypoints; describe ``extra_points`` in the same forward pass.

        Args:
            image: ``[C, H, W]`` or ``[1, C, H, W]`` float in ``[0, 1]``, ``C`` = 1 (gray) or 3 (RGB), on the
                extractor's device; not modified.
            extra_points: optional ``[M, 2]`` float (x, y) pixels inside the image (e.g. line junctions).

        Returns:
            ``(features, extra_descriptors)``: :class:`Features` (keypoints ``[N, 2]``, scores ``[N]``
            descending, descriptors ``[N, D]``, ``image_size`` ``(W, H)``) and ``[M, D]`` (None without
            ``extra_points``), on the extractor's device and dtype (float32).
        """
        img = self._check_image(image)
        h, w = int(img.shape[-2]), int(img.shape[-1])
        pts = self._check_points(extra_points, w, h)
        with torch.no_grad():
            kpts, scores, desc, extra = self._extract(img, pts)
        return Features(keypoints=kpts, scores=scores, descriptors=desc, image_size=(w, h)), extra

    def describe(self, image: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Descriptors ``[M, D]`` of ``points`` ``[M, 2]`` (x, y pixels) in ``image`` (see :meth:`extract`)."""
        if points is None:
            raise TypeError("describe() needs points: a [M, 2] float tensor of (x, y) pixels")
        _, extra = self.extract(image, points)
        assert extra is not None
        return extra

    def forward(self, image: torch.Tensor,
                extra_points: torch.Tensor | None = None) -> tuple[Features, torch.Tensor | None]:
        """Same as :meth:`extract`."""
        return self.extract(image, extra_points)

    def train(self, mode: bool = True) -> Extractor:  # noqa: D401
        """Frozen extractor: stays in evaluation mode whatever ``mode`` is."""
        return super().train(False)

    @property
    def device(self) -> torch.device:
        for t in self.parameters():
            return t.device
        for t in self.buffers():
            return t.device
        return torch.device("cpu")

    @property
    def dtype(self) -> torch.dtype:
        for t in self.parameters():
            return t.dtype
        return torch.float32

    # ------------------------------------------------------------------ to implement
    @abc.abstractmethod
    def _extract(self, image: torch.Tensor, points: torch.Tensor | None
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Keypoints ``[N, 2]``, scores ``[N]`` (descending), descriptors ``[N, D]`` and the descriptors of
        ``points`` ``[M, D]`` (or None) of ``image`` ``[1, C, H, W]`` (validated, model dtype and device)."""

    def _load_weights(self, path, device: torch.device | None, key: str | None = None) -> None:
        """Load the state dict at ``path`` (``ckpt[key]`` if given) into ``self.net``, move to ``device``
        (None: CPU) and freeze."""
        load_into(self.net, load_state_dict(path, key=key), path)
        self.weights_path = path
        self.to(device if device is not None else "cpu")
        self.eval()

    # ------------------------------------------------------------------ input checks
    def _point_bounds(self, w: int, h: int) -> tuple[float, float, float, float]:
        """Accepted ``(x_min, x_max, y_min, y_max)`` of extra points (inclusive)."""
        return -0.5, w - 0.5, -0.5, h - 0.5

    def _check_image(self, image: torch.Tensor) -> torch.Tensor:
        if not isinstance(image, torch.Tensor):
            raise TypeError(f"image must be a torch.Tensor [C, H, W] or [1, C, H, W], got {type(image).__name__}")
        if not image.is_floating_point():
            raise TypeError(f"image must be a float tensor with values in [0, 1], got dtype {image.dtype}")
        if image.dim() == 4:
            if image.shape[0] != 1:
                raise ValueError(f"image batch size must be 1, got shape {tuple(image.shape)}")
            img = image
        elif image.dim() == 3:
            img = image[None]
        else:
            raise ValueError(f"image must be [C, H, W] or [1, C, H, W], got shape {tuple(image.shape)}")
        c, h, w = (int(s) for s in img.shape[1:])
        if c not in (1, 3):
            raise ValueError(f"image must have 1 (gray) or 3 (RGB) channels, got {c} (shape {tuple(image.shape)})")
        if h == 0 or w == 0:
            raise ValueError(f"image is empty: shape {tuple(image.shape)}")
        if h < self.min_size or w < self.min_size:
            raise ValueError(f"image of {w}x{h} pixels (W x H) is too small for {self.name or type(self).__name__}: "
                             f"each side must be at least {self.min_size} pixels")
        if image.device != self.device:
            raise ValueError(f"image is on {image.device} but the extractor is on {self.device}; move one of them")
        if not bool(torch.isfinite(img).all()):
            raise ValueError("image contains NaN or infinite values")
        lo, hi = float(img.min()), float(img.max())
        if lo < 0.0 or hi > 1.0:
            raise ValueError(f"image values must lie in [0, 1] (got min {lo:.4g}, max {hi:.4g}); divide uint8 by 255")
        return img.to(self.dtype)

    def _check_points(self, points: torch.Tensor | None, w: int, h: int) -> torch.Tensor | None:
        if points is None:
            return None
        if not isinstance(points, torch.Tensor):
            raise TypeError(f"extra points must be a torch.Tensor [M, 2], got {type(points).__name__}")
        if not points.is_floating_point():
            raise TypeError(f"extra points must be a float tensor [M, 2] of (x, y) pixels, got dtype {points.dtype}")
        if points.dim() != 2 or points.shape[1] != 2:
            raise ValueError(f"extra points must have shape [M, 2] (x, y), got {tuple(points.shape)}")
        if points.device != self.device:
            raise ValueError(f"extra points are on {points.device} but the extractor is on {self.device}")
        if not bool(torch.isfinite(points).all()):
            raise ValueError("extra points contain NaN or infinite values")
        x0, x1, y0, y1 = self._point_bounds(w, h)
        if points.shape[0] > 0:
            xs, ys = points[:, 0], points[:, 1]
            bad = (xs < x0) | (xs > x1) | (ys < y0) | (ys > y1)
            if bool(bad.any()):
                i = int(bad.nonzero()[0, 0])
                raise ValueError(f"{int(bad.sum())} extra point(s) lie outside the image [{x0}, {x1}] x [{y0}, {y1}] "
                                 f"(first: index {i}, (x, y) = ({float(xs[i]):.3f}, {float(ys[i]):.3f}))")
        return points.to(self.dtype)


# ---------------------------------------------------------------------- helpers shared by the extractors
def check_max_keypoints(max_keypoints: int | None, unlimited: int | None) -> int | None:
    """``max_keypoints`` if > 0, else ``unlimited`` (the extractor's spelling of "no limit"); TypeError unless
    an int or None."""
    if max_keypoints is not None and not isinstance(max_keypoints, int):
        raise TypeError(f"max_keypoints must be an int or None, got {type(max_keypoints).__name__}")
    return max_keypoints if (max_keypoints is not None and max_keypoints > 0) else unlimited


def to_rgb(image: torch.Tensor) -> torch.Tensor:
    """``[B, 1|3, H, W]`` -> ``[B, 3, H, W]`` (a gray image is repeated on the three channels)."""
    return image.expand(-1, 3, -1, -1) if image.shape[1] == 1 else image


def to_gray(image: torch.Tensor) -> torch.Tensor:
    """``[B, 1|3, H, W]`` -> ``[B, 1, H, W]``; RGB weighted 0.299, 0.587, 0.114 (docs/reference.md §5.1)."""
    if image.shape[1] == 1:
        return image
    scale = image.new_tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    return (image * scale).sum(1, keepdim=True)


def bilinear_sample_pixels(dense: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``[M, D]`` bilinear samples of ``dense`` ``[D, H, W]`` (element ``[:, i, j]`` at pixel (x, y) = (j, i)) at
    ``points`` ``[M, 2]`` (x, y), clamped to ``[0, W-1] x [0, H-1]``; bit for bit ``dense[:, y, x]`` at integers."""
    d, h, w = dense.shape
    if points.shape[0] == 0:
        return dense.new_zeros(0, d)
    x = points[:, 0].to(dense.dtype).clamp(0, w - 1)
    y = points[:, 1].to(dense.dtype).clamp(0, h - 1)
    x0f, y0f = x.floor(), y.floor()
    ax, ay = x - x0f, y - y0f  # weights of the right / lower neighbour
    x0, y0 = x0f.long(), y0f.long()
    x1, y1 = (x0 + 1).clamp(max=w - 1), (y0 + 1).clamp(max=h - 1)
    flat = dense.reshape(d, h * w)
    v00, v01, v10, v11 = flat[:, y0 * w + x0], flat[:, y0 * w + x1], flat[:, y1 * w + x0], flat[:, y1 * w + x1]
    # At an integer position ax = ay = 0, so every other term is an exact 0 * v and the sum is v00.
    top = v00 * (1 - ax) + v01 * ax
    bot = v10 * (1 - ax) + v11 * ax
    return (top * (1 - ay) + bot * ay).t()


def load_state_dict(path: PathLike, key: str | None = None) -> dict[str, torch.Tensor]:
    """Read a checkpoint on the CPU (``weights_only``); take ``ckpt[key]`` if present; float -> float32.
    A ValueError names the file when it holds no state dict of tensors, or a tensor with NaN or infinity."""
    path = Path(path)
    try:
        ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt file, pickle not allowed under weights_only, not a torch file
        raise ValueError(f"cannot read weights file {path}: {e}") from e
    if key is not None and isinstance(ckpt, dict) and key in ckpt and isinstance(ckpt[key], dict):
        ckpt = ckpt[key]
    if not isinstance(ckpt, dict) or not all(isinstance(v, torch.Tensor) for v in ckpt.values()):
        raise ValueError(f"weights file {path} does not hold a state dict of tensors")
    bad = sorted(str(k) for k, v in ckpt.items() if v.is_floating_point() and not bool(torch.isfinite(v).all()))
    if bad:
        raise ValueError(f"weights file '{path}': non-finite values (NaN or infinity) in {', '.join(bad[:5])}"
                         f"{f' and {len(bad) - 5} more' if len(bad) > 5 else ''}: the weights are damaged")
    return {k: (v.float() if v.is_floating_point() else v) for k, v in ckpt.items()}


def load_into(module: torch.nn.Module, state: dict[str, torch.Tensor], path: PathLike) -> None:
    """``module.load_state_dict(state, strict=True)`` with an error naming the file and the keys."""
    own = module.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [k for k in own if k in state and tuple(own[k].shape) != tuple(state[k].shape)]
    if missing or unexpected or shapes:
        raise ValueError(f"weights file {path} does not fit {type(module).__name__}: "
                         f"missing keys {missing[:5]}{'...' if len(missing) > 5 else ''}, "
                         f"unexpected keys {unexpected[:5]}{'...' if len(unexpected) > 5 else ''}, "
                         f"wrong shapes {shapes[:5]}")
    module.load_state_dict(state, strict=True)


def sort_by_score(*tensors: torch.Tensor, scores: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Reorder ``scores`` and each of ``tensors`` (first dim) by descending score (stable)."""
    order = torch.argsort(scores, descending=True, stable=True)
    return (scores[order],) + tuple(t[order] for t in tensors)


__all__ = ["Extractor", "to_rgb", "to_gray", "bilinear_sample_pixels", "load_state_dict", "load_into", "sort_by_score",
           "check_max_keypoints"]
