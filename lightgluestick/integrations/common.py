"""What both adapters share: the matcher input of one view from plain arrays, and building the matcher."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from ..weights import FEATURE_DIMS

ArrayLike = np.ndarray | torch.Tensor


def _tensor(x: ArrayLike, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    t = x if isinstance(x, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(x))
    return t.to(device=device, dtype=dtype).contiguous()


def view_inputs(i: int, nodes: ArrayLike, node_scores: ArrayLike, descriptors: ArrayLike,
                lines_junc_idx: ArrayLike, line_scores: ArrayLike, image_size: Sequence[float] | None,
                device: torch.device) -> dict[str, Any]:
    """The matcher input keys of view ``i`` (batch size 1), as :meth:`Wireframe.matcher_inputs` builds them,
    from ``nodes`` ``[N, 2]`` (x, y) pixels as the matcher sees them (junctions first), ``node_scores`` ``[N]``,
    ``descriptors`` ``[N, D]``, ``lines_junc_idx`` ``[L, 2]`` (node of each endpoint; any integer or integral
    float dtype), ``line_scores`` ``[L]`` and ``image_size`` ``(W, H)`` for the matcher's normalisation (None:
    the official front-end's demo).

    Returns:
        ``keypoints{i}`` [1, N, 2], ``keypoint_scores{i}`` [1, N], ``descriptors{i}`` [1, N, D],
        ``lines{i}`` [1, L, 2, 2] (the nodes at ``lines_junc_idx``), ``lines_junc_idx{i}`` [1, L, 2] int64,
        ``line_scores{i}`` [1, L], ``view{i}`` (``{"image_size": [1, 2]}`` or empty).
    """
    kp = _tensor(nodes, torch.float32, device).reshape(-1, 2)
    jidx = _tensor(lines_junc_idx, torch.int64, device).reshape(-1, 2)
    n = kp.shape[0]
    if jidx.numel() and (int(jidx.min()) < 0 or int(jidx.max()) >= n):
        raise ValueError(f"lines_junc_idx of view {i} must index its {n} nodes, got values in "
                         f"[{int(jidx.min())}, {int(jidx.max())}]")
    desc = _tensor(descriptors, torch.float32, device)
    if desc.ndim != 2 or desc.shape[0] != n:
        raise ValueError(f"descriptors of view {i} must be [N, D] with N = {n} nodes, got {tuple(desc.shape)}")
    view: dict[str, torch.Tensor] = {}
    if image_size is not None:
        w, h = (float(v) for v in image_size)
        view["image_size"] = torch.tensor([[w, h]], device=device)
    return {
        f"keypoints{i}": kp[None],
        f"keypoint_scores{i}": _tensor(node_scores, torch.float32, device).reshape(n)[None],
        f"descriptors{i}": desc[None],
        f"lines{i}": kp[jidx].reshape(-1, 2, 2)[None],
        f"lines_junc_idx{i}": jidx[None],
        f"line_scores{i}": _tensor(line_scores, torch.float32, device).reshape(jidx.shape[0])[None],
        f"view{i}": view,
    }


#: descriptor size of each front-end's features (:data:`lightgluestick.weights.FEATURE_DIMS`)
DESCRIPTOR_DIM = FEATURE_DIMS


def build_matcher(weights: Any = None, features: str = "aliked", input_dim: int | None = None,
                  device: str | torch.device | None = None, **options: Any) -> torch.nn.Module:
    """A LightGlueStick in eval mode on ``device`` (None: CUDA when available): ``weights`` (a name, a path;
    None: the package's default for ``features``), ``options`` (``depth_confidence``, ``width_confidence``,
    ``filter_threshold``; None values are left to the checkpoint)."""
    from ..frontend import resolve_device
    from ..matching import LightGlueStick
    from ..weights import matcher_weights

    if features not in DESCRIPTOR_DIM:
        raise ValueError(f"features must be one of {sorted(DESCRIPTOR_DIM)}, got {features!r}")
    weights = matcher_weights(weights, features)
    dim = DESCRIPTOR_DIM[features] if input_dim is None else int(input_dim)
    opts = {k: v for k, v in options.items() if v is not None}
    return LightGlueStick(weights=weights, input_dim=dim, **opts).to(resolve_device(device)).eval()


def extract_with_segments(frontend: Any, image: Any, segments: Any) -> tuple[Any, tuple[int, int]]:
    """``(wireframe, (W, H))``: the :class:`~lightgluestick.types.Wireframe` of ``image`` on the given
    ``segments`` ``[L, 2, 2]`` (original pixels, the package convention; scores: the front-end's default
    ``sqrt(length)``) and the original image's size."""
    full, size = frontend.load(image)
    return frontend.extract_loaded(full, size, image, segments=segments), size


def match_with_segments(pipeline: Any, image0: Any, image1: Any, segments0: Any, segments1: Any) -> Any:
    """``pipeline.match`` of two images on the given segments ``[L, 2, 2]`` (original pixels, the package
    convention): the :class:`~lightgluestick.pipeline.MatchResult`, whose ``line_matches`` index the rows
    of ``segments0`` / ``segments1``. The one place the adapters and their tests name ``Pipeline.match``'s
    segment arguments."""
    return pipeline.match(image0, image1, segments0=segments0, segments1=segments1)


__all__ = ["view_inputs", "build_matcher", "DESCRIPTOR_DIM", "extract_with_segments", "match_with_segments"]
