"""SuperPoint (DeTone et al., CVPRW 2018) as the official LightGlueStick front-end runs it.

Our own implementation of the Magic Leap architecture and of the post-processing of the official
``lightgluestick/superpoint.py`` (LGS, docs/reference.md §5.1 and its addenda), so that the official
matcher weights get the features they were trained on. The weights (``superpoint_v1.pth``) are under
Magic Leap's **non-commercial** licence: they are never shipped; pass a path or a URL.

Coordinates. The official code returns the integer pixel index of each detection **plus 0.5** (the
pixel-corner convention), while its descriptors are sampled at the integer index with the "legacy"
formula. In this package's convention (centre of the top-left pixel = (0, 0)) the keypoint is the
integer index itself, i.e. official − 0.5; ``official_coordinates=True`` returns the official values.
"""

from __future__ import annotations

import os

import torch
import torch.nn.functional as F
from torch import nn

from ..weights import FEATURE_TYPES, REGISTRY, resolve
from .base import Extractor, PathLike, check_max_keypoints, sort_by_score, to_gray


class SuperPointNet(nn.Module):
    """The Magic Leap network; parameter names are those of ``superpoint_v1.pth``.

    Encoder: conv1a, conv1b, pool, conv2a, conv2b, pool, conv3a, conv3b, pool, conv4a, conv4b
    (3x3, stride 1, padding 1, each + ReLU; pool = max 2x2 stride 2). Detector head ReLU(convPa 3x3)
    -> convPb 1x1 (65 channels). Descriptor head ReLU(convDa 3x3) -> convDb 1x1 (docs/reference.md §5.1
    addenda, LGS ``superpoint.py#L173-235``).
    """

    def __init__(self, descriptor_dim: int = 256) -> None:
        super().__init__()
        c1, c2, c3, c4, c5 = 64, 64, 128, 128, 256
        conv = lambda i, o, k: nn.Conv2d(i, o, kernel_size=k, stride=1, padding=k // 2)  # noqa: E731
        self.conv1a, self.conv1b = conv(1, c1, 3), conv(c1, c1, 3)
        self.conv2a, self.conv2b = conv(c1, c2, 3), conv(c2, c2, 3)
        self.conv3a, self.conv3b = conv(c2, c3, 3), conv(c3, c3, 3)
        self.conv4a, self.conv4b = conv(c3, c4, 3), conv(c4, c4, 3)
        self.convPa, self.convPb = conv(c4, c5, 3), conv(c5, 65, 1)
        self.convDa, self.convDb = conv(c4, c5, 3), conv(c5, descriptor_dim, 1)

    def forward(self, gray: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``gray`` ``[B, 1, H, W]`` -> dense scores ``[B, 8h, 8w]`` and descriptors ``[B, D, h, w]``,
        ``h = floor(H / 8)``, ``w = floor(W / 8)``; descriptors L2-normalised over channels."""
        x = gray
        for a, b in ((self.conv1a, self.conv1b), (self.conv2a, self.conv2b), (self.conv3a, self.conv3b)):
            x = F.relu(b(F.relu(a(x))))
            x = F.max_pool2d(x, kernel_size=2, stride=2)
        x = F.relu(self.conv4b(F.relu(self.conv4a(x))))
        logits = self.convPb(F.relu(self.convPa(x)))
        prob = torch.softmax(logits, 1)[:, :-1]  # drop the dustbin
        b, _, h, w = prob.shape
        # depth-to-space: channel c = 8 dy + dx (LGS superpoint.py#L225-228)
        scores = prob.permute(0, 2, 3, 1).reshape(b, h, w, 8, 8).permute(0, 1, 3, 2, 4).reshape(b, h * 8, w * 8)
        desc = F.normalize(self.convDb(F.relu(self.convDa(x))), p=2, dim=1)
        return scores, desc


def simple_nms(scores: torch.Tensor, radius: int) -> torch.Tensor:
    """The official max-pool NMS, two suppression iterations (LGS ``superpoint.py#L59-79``), of ``scores``
    ``[B, H, W]`` in windows of ``2 radius + 1``: the scores at the kept positions, 0 elsewhere."""

    def pool(t: torch.Tensor) -> torch.Tensor:
        return F.max_pool2d(t, kernel_size=2 * radius + 1, stride=1, padding=radius)

    zeros = torch.zeros_like(scores)
    keep = scores == pool(scores)
    for _ in range(2):
        suppressed = pool(keep.float()) > 0
        rest = torch.where(suppressed, zeros, scores)
        keep = keep | ((rest == pool(rest)) & ~suppressed)
    return torch.where(keep, scores, zeros)


def sample_descriptors_legacy(dense: torch.Tensor, points: torch.Tensor, stride: int = 8) -> torch.Tensor:
    """The official "legacy" keypoint descriptor sampler (LGS ``superpoint.py`` ``sample_descriptors``).

    ``[M, D]`` of ``dense`` ``[1, D, h, w]`` at ``points`` ``[M, 2]`` (x, y) **integer pixel indices** (the
    package convention; the official code calls it before adding 0.5): per axis ``g = (k - s/2 + 0.5) /
    (s w - s/2 - 0.5) * 2 - 1`` (``s`` = ``stride``), bilinear ``grid_sample`` with ``align_corners=True``,
    then L2 normalisation (docs/reference.md §5.1).
    """
    _check_dense(dense, points)
    b, c, h, w = dense.shape
    k = points[None].to(dense.dtype) - stride / 2 + 0.5
    k = k / torch.tensor([(w * stride - stride / 2 - 0.5), (h * stride - stride / 2 - 0.5)]).to(k)[None]
    k = k * 2 - 1
    out = F.grid_sample(dense, k.view(b, 1, -1, 2), mode="bilinear", align_corners=True)
    return F.normalize(out.reshape(b, c, -1), p=2, dim=1)[0].t()


def sample_descriptors_corner(dense: torch.Tensor, points: torch.Tensor, stride: int = 8) -> torch.Tensor:
    """The official wireframe junction sampler, "corner convention" (LGS ``wireframe.py#L8-19``).

    ``[M, D]`` of ``dense`` ``[1, D, h, w]`` at ``points`` ``[M, 2]`` (x, y) as the official code passes them
    (means of raw pytlsd endpoints, not shifted here): per axis ``g = x / (s w) * 2 - 1`` (``s`` = ``stride``;
    the official wireframe uses ``H_image // h``), bilinear ``grid_sample`` with ``align_corners=False``, then
    L2 normalisation (docs/reference.md §5.1, wireframe item 6); not the keypoints' formula
    (:func:`sample_descriptors_legacy`).
    """
    _check_dense(dense, points)
    b, c, h, w = dense.shape
    k = points[None].to(dense.dtype)
    k = k / (k.new_tensor([w, h]) * stride) * 2 - 1
    out = F.grid_sample(dense, k.view(b, 1, -1, 2), mode="bilinear", align_corners=False)
    return F.normalize(out.reshape(b, c, -1), p=2, dim=1)[0].t()


def _check_dense(dense: torch.Tensor, points: torch.Tensor) -> None:
    if not isinstance(dense, torch.Tensor) or dense.dim() != 4 or dense.shape[0] != 1:
        raise ValueError(f"dense descriptors must be [1, D, h, w], got {getattr(dense, 'shape', type(dense))}")
    if not isinstance(points, torch.Tensor) or points.dim() != 2 or points.shape[1] != 2:
        raise ValueError(f"points must be [M, 2] (x, y), got {getattr(points, 'shape', type(points))}")
    if not points.is_floating_point():
        raise TypeError(f"points must be float, got {points.dtype}")


class SuperPoint(Extractor):
    """SuperPoint keypoints and 256-D descriptors with the official LightGlueStick post-processing.

    Post-processing, in the official order (LGS ``superpoint.py#L240-333``): NMS with two suppression
    iterations, border removal (score −1 on the first/last ``remove_borders`` rows and columns of the
    ``8 floor(H/8) x 8 floor(W/8)`` score map), threshold (strict ``>``), ``torch.topk(sorted=True)``;
    descriptors from the L2-normalised dense map by the legacy sampler at the integer positions.

    Coordinates: the package convention (official − 0.5, the integer pixel index) unless
    ``official_coordinates`` (exactly the official ``+0.5`` output). The matcher hardly cares: positions
    enter only through a rotary encoding of ``(k − size/2) / (max(w, h)/2)`` in self-attention and ALMP,
    where ``q_i·k_j`` depends on ``k̂_j − k̂_i`` (docs/reference.md §5.2; the fallback ``size = 1 + max − min``
    is shift-invariant too), so only the 0.5 px shift of the keypoints relative to the junctions (from the
    unshifted LSD endpoints) remains. The wireframe's keypoint removal, however, compares keypoints with LSD
    endpoints at an absolute radius (< 3 px; official: +0.5 keypoints against raw endpoints, §5.1 addenda):
    ``official_coordinates=True`` reproduces the official wireframe.

    Extra points (junctions), in the returned keypoints' convention, are described by ``junction_sampling``:
    ``"legacy"`` (default) with the keypoints' sampler, so a keypoint's position reproduces its descriptor;
    ``"corner"`` as the official wireframe: :func:`sample_descriptors_corner` of the points **as given**,
    stride ``H // h`` (the official pipeline feeds it raw pytlsd endpoint means, in the package convention,
    though the formula was written for pixel corners).

    Args:
        weights: path or URL of ``superpoint_v1.pth`` (or the registry name ``"superpoint"`` with
            ``download=True``). Required: the weights are not shipped (non-commercial licence).
        max_keypoints: top-k (``None`` or ``<= 0``: all detections; official demo 2048).
        detection_threshold, nms_radius, remove_borders: 0.005 (strict ``>``), 4, 4 (0 disables).
        official_coordinates, junction_sampling: see above (``"legacy"`` or ``"corner"``).
        border_from_image_size: the official behaviour when the data holds an ``image_size``: bottom/right
            borders cut at ``H − remove_borders`` / ``W − remove_borders`` of the (smaller) score map, so for
            ``H % 8`` in 1..3 only part of the bottom border goes and none for ``H % 8 >= 4`` (§5.1 addenda).
            Default False, as the official demo (which passes no ``image_size``).
        download: allow downloading ``weights`` given as the registry name or a URL (online only).
        device: torch device (default CPU).

    Keypoint order: with ``official_coordinates`` the official one (``topk`` order beyond ``max_keypoints``
    detections, else row-major); otherwise descending score (stable: ties keep the official order).
    """

    name = "superpoint"
    min_size = 8

    def __init__(self, weights: PathLike | None = None, max_keypoints: int | None = 2048,
                 detection_threshold: float = 0.005, nms_radius: int = 4, remove_borders: int = 4,
                 official_coordinates: bool = False, junction_sampling: str = "legacy",
                 border_from_image_size: bool = False, download: bool = False,
                 device: torch.device | None = None) -> None:
        super().__init__()
        if weights is None:
            spec = REGISTRY[FEATURE_TYPES["superpoint"].extractor_weights]
            raise ValueError("SuperPoint weights are not shipped (Magic Leap non-commercial licence): pass weights=PATH "
                             f"to superpoint_v1.pth, or weights='superpoint' with download=True to fetch {spec.url}")
        self.max_keypoints = check_max_keypoints(max_keypoints, -1)
        if junction_sampling not in ("legacy", "corner"):
            raise ValueError(f"junction_sampling must be 'legacy' or 'corner', got {junction_sampling!r}")
        if int(nms_radius) < 0 or int(remove_borders) < 0:
            raise ValueError("nms_radius and remove_borders must be >= 0")
        self.detection_threshold = float(detection_threshold)
        self.nms_radius = int(nms_radius)
        self.remove_borders = int(remove_borders)
        self.official_coordinates = bool(official_coordinates)
        self.junction_sampling = junction_sampling
        self.border_from_image_size = bool(border_from_image_size)
        self.descriptor_dim = FEATURE_TYPES["superpoint"].descriptor_dim
        self.net = SuperPointNet(self.descriptor_dim)
        self._load_weights(self._weights_path(weights, download), device)

    @staticmethod
    def _weights_path(weights: PathLike, download: bool):
        w = str(weights)
        if w.startswith(("http://", "https://")):
            if not download:
                raise ValueError(f"weights is a URL ({w}): pass download=True to fetch it, or a local path")
            from pathlib import Path

            import torch.hub

            cache = Path(torch.hub.get_dir()) / "lightgluestick"
            cache.mkdir(parents=True, exist_ok=True)
            target = cache / os.path.basename(w.split("?")[0])
            if not target.is_file():
                torch.hub.download_url_to_file(w, str(target))
            return target
        return resolve(weights, download=download)

    # ------------------------------------------------------------------ dense and sparse outputs
    def dense_outputs(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Dense scores ``[1, 8h, 8w]`` and L2-normalised descriptors ``[1, 256, h, w]`` of a validated
        ``[1, C, H, W]`` image (``h = floor(H/8)``); RGB is converted to gray first."""
        return self.net(to_gray(image))

    def _detect(self, scores: torch.Tensor, image_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """Official sparse detection on dense scores ``[1, Hs, Ws]`` -> integer (x, y) ``[N, 2]``, scores ``[N]``."""
        s = simple_nms(scores, self.nms_radius) if self.nms_radius > 0 else scores.clone()
        rb = self.remove_borders
        if rb:
            s[:, :rb] = -1
            s[:, :, :rb] = -1
            if self.border_from_image_size:
                # LGS superpoint.py#L246-250: int(h) - rb on a map of 8 floor(H/8) rows
                h, w = image_hw
                s[:, h - rb :] = -1
                s[:, :, w - rb :] = -1
            else:
                s[:, -rb:] = -1
                s[:, :, -rb:] = -1
        best = torch.where(s > self.detection_threshold)  # strict >
        kp = torch.stack(best[1:3], dim=-1)  # (row, col), row-major order
        sc = s[best]
        if 0 < self.max_keypoints < len(kp):
            sc, idx = torch.topk(sc, self.max_keypoints, dim=0, sorted=True)
            kp = kp[idx]
        return torch.flip(kp, [1]).to(scores.dtype), sc

    def _point_bounds(self, w: int, h: int) -> tuple[float, float, float, float]:
        if self.official_coordinates:
            return 0.0, float(w), 0.0, float(h)
        return super()._point_bounds(w, h)

    def _extract(self, image: torch.Tensor, points: torch.Tensor | None
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        h, w = int(image.shape[-2]), int(image.shape[-1])
        scores, dense = self.dense_outputs(image)
        kp, sc = self._detect(scores, (h, w))
        desc = sample_descriptors_legacy(dense, kp, 8)
        extra = None
        if points is not None and self.junction_sampling == "corner":
            extra = sample_descriptors_corner(dense, points, h // dense.shape[2])  # LGS wireframe.py#L183
        elif points is not None:
            extra = sample_descriptors_legacy(dense, points - 0.5 if self.official_coordinates else points, 8)
        if self.official_coordinates:
            return kp + 0.5, sc, desc, extra
        sc, kp, desc = sort_by_score(kp, desc, scores=sc)
        return kp, sc, desc, extra


__all__ = ["SuperPoint", "SuperPointNet", "simple_nms", "sample_descriptors_legacy", "sample_descriptors_corner"]
