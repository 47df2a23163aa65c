"""Shared data types and conventions (imports nothing else from the package).

Coordinates, fixed once here: ``(x, y)`` pixels of the image *as given* (``x`` column, ``y`` row), **the
centre of the top-left pixel is (0, 0)** (``cv2.warpPerspective``'s convention and the shipped datasets').
Converted at the edges: official SuperPoint's ``integer + 0.5`` (kept where parity is asked for,
:mod:`lightgluestick.features.superpoint`) and OpenCV LSD's ``0.5 / scale`` px offset from pytlsd
(:mod:`lightgluestick.lines.lsd`). Shapes: ``N`` keypoints, ``L`` segments, ``J`` junctions, ``D`` channels.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch

ImageSize = tuple[int, int]  # (W, H) in pixels


@dataclass
class Features:
    """Local features of one image.

    Attributes:
        keypoints: ``[N, 2]`` float, (x, y) pixels.
        scores: ``[N]`` float detection scores.
        descriptors: ``[N, D]`` float, one row per keypoint (L2-normalised for the shipped extractors).
        image_size: ``(W, H)`` of the image the features come from.
    """

    keypoints: torch.Tensor
    scores: torch.Tensor
    descriptors: torch.Tensor
    image_size: ImageSize

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    def to(self, device) -> Features:
        return replace(self, keypoints=self.keypoints.to(device), scores=self.scores.to(device),
                       descriptors=self.descriptors.to(device))


@dataclass
class Lines:
    """Line segments of one image.

    Attributes:
        segments: ``[L, 2, 2]`` float, ``segments[l, e]`` = (x, y) of endpoint ``e`` of segment ``l``.
        scores: ``[L]`` float ranking scores (higher = better), sorted descending by the detectors.
        image_size: ``(W, H)``, or None when unknown (user-given segments).
    """

    segments: torch.Tensor
    scores: torch.Tensor
    image_size: ImageSize | None = None

    def __len__(self) -> int:
        return int(self.segments.shape[0])


@dataclass
class Wireframe:
    """The graph LightGlueStick matches: nodes = ``[J junctions; K keypoints]``.

    Attributes:
        nodes: ``[J + K, 2]`` (x, y) pixels, the ``J`` junctions first.
        node_scores: ``[J + K]``.
        node_descriptors: ``[J + K, D]``.
        num_junctions: ``J``.
        lines: ``[L, 2, 2]`` segments snapped to their junctions (``lines[l, e] == nodes[lines_junc_idx[l, e]]``).
        lines_junc_idx: ``[L, 2]`` int64 node index of each endpoint (``< J``).
        line_scores: ``[L]`` normalised line scores.
        orig_lines: ``[L, 2, 2]`` the detected segments before snapping (what users draw).
        line_index: ``[L]`` int64 row of each line in the detector's :class:`Lines`.
        keypoint_index: ``[K]`` int64 row in :class:`Features` of node ``J + k``.
        image_size: ``(W, H)``.
    """

    nodes: torch.Tensor
    node_scores: torch.Tensor
    node_descriptors: torch.Tensor
    num_junctions: int
    lines: torch.Tensor
    lines_junc_idx: torch.Tensor
    line_scores: torch.Tensor
    orig_lines: torch.Tensor
    line_index: torch.Tensor
    keypoint_index: torch.Tensor
    image_size: ImageSize
    extras: dict[str, torch.Tensor] = field(default_factory=dict)
    #: processed px per original px (x, y): ``(1, 1)`` unless the front-end resized the image
    scale: tuple[float, float] = (1.0, 1.0)

    num_nodes = property(lambda self: int(self.nodes.shape[0]))
    num_lines = property(lambda self: int(self.lines.shape[0]))

    def matcher_inputs(self, i: int, with_image_size: bool = True) -> dict[str, torch.Tensor]:
        """The official matcher inputs of view ``i`` (0 or 1), batch size 1: ``keypoints{i}`` ``[1, N, 2]``,
        ``keypoint_scores{i}`` ``[1, N]``, ``descriptors{i}`` ``[1, N, D]``, ``lines{i}`` ``[1, L, 2, 2]``,
        ``lines_junc_idx{i}`` ``[1, L, 2]``, ``line_scores{i}`` ``[1, L]`` and ``view{i}`` = ``{"image_size":
        [1, 2]}`` (``(W, H)``; omitted when ``with_image_size`` is False, as the official demo does)."""
        w, h = self.image_size
        view = {"image_size": torch.tensor([[float(w), float(h)]], device=self.nodes.device)} if with_image_size else {}
        return {
            f"keypoints{i}": self.nodes[None],
            f"keypoint_scores{i}": self.node_scores[None],
            f"descriptors{i}": self.node_descriptors[None],
            f"lines{i}": self.lines[None],
            f"lines_junc_idx{i}": self.lines_junc_idx[None],
            f"line_scores{i}": self.line_scores[None],
            f"view{i}": view,
        }


def pair_inputs(wf0: Wireframe, wf1: Wireframe, with_image_size: bool = True) -> dict[str, torch.Tensor]:
    """Matcher input dictionary (batch size 1) for a pair of wireframes."""
    data = wf0.matcher_inputs(0, with_image_size)
    data.update(wf1.matcher_inputs(1, with_image_size))
    return data
