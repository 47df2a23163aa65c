"""Wireframe: merge line endpoints into junctions and join them with the keypoints (layer: lines).

Reproduces the official front-end (docs/reference.md §5.1 "Wireframe" items 1-8 and addenda;
LGS ``lightgluestick/wireframe.py``) without scikit-learn:

1. line scores / (max + 1e-8) (only when there are lines);
2. keypoints closer than ``radius`` (strict ``<``) to any **original** endpoint are dropped;
3. single-linkage clustering of the 2L endpoints (order l0.e0, l0.e1, l1.e0, ...), links at distance
   ``<= radius`` (= sklearn ``DBSCAN(eps=radius, min_samples=1)``), numbered by first appearance;
4. junction = mean of its endpoints, junction score = mean of their normalised line scores;
5. snapped lines = junctions[labels], ``lines_junc_idx`` = labels (a short line's ends may share one);
6. junction descriptors from a user callable (the official one samples the dense SuperPoint map
   with the "corner" convention);
7. nodes = [junctions; kept keypoints], scores and descriptors in the same order.

Coordinates come out in whatever convention the lines and keypoints share (package or official).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..types import Features, Lines, Wireframe

# keypoint-endpoint distance matrix is built in blocks of at most this many entries
_BLOCK = 1 << 22


@dataclass
class Junctions:
    """Line endpoints merged into junctions.

    Attributes:
        junctions: ``[J, 2]`` (x, y) cluster means, numbered by first appearance of a member.
        junction_scores: ``[J]`` mean normalised line score of the member endpoints.
        lines_junc_idx: ``[L, 2]`` int64 junction index of each endpoint.
        snapped: ``[L, 2, 2]`` lines re-expressed through their junctions (``junctions[lines_junc_idx]``).
        line_scores: ``[L]`` line scores divided by (max + 1e-8) (unchanged when L = 0).
    """

    junctions: torch.Tensor
    junction_scores: torch.Tensor
    lines_junc_idx: torch.Tensor
    snapped: torch.Tensor
    line_scores: torch.Tensor

    def __len__(self) -> int:
        return int(self.junctions.shape[0])


def _check_lines(lines: Lines) -> None:
    if not isinstance(lines, Lines):
        raise TypeError(f"lines must be lightgluestick.types.Lines, got {type(lines).__name__}")
    seg, sc = lines.segments, lines.scores
    if not isinstance(seg, torch.Tensor) or not isinstance(sc, torch.Tensor):
        raise TypeError("Lines.segments and Lines.scores must be tensors")
    if seg.ndim != 3 or tuple(seg.shape[1:]) != (2, 2):
        raise ValueError(f"Lines.segments must be [L, 2, 2], got {tuple(seg.shape)}")
    if not seg.is_floating_point():
        raise TypeError(f"Lines.segments must be float, got {seg.dtype}")
    if tuple(sc.shape) != (seg.shape[0],):
        raise ValueError(f"Lines.scores must be [{seg.shape[0]}], got {tuple(sc.shape)}")
    if sc.device != seg.device:
        raise ValueError(f"Lines.segments ({seg.device}) and Lines.scores ({sc.device}) are on different devices")
    if not bool(torch.isfinite(seg).all()) or not bool(torch.isfinite(sc).all()):
        raise ValueError("Lines contain NaN or infinite values")


def _check_radius(radius: float) -> float:
    if isinstance(radius, bool) or not isinstance(radius, (int, float, np.integer, np.floating)):
        raise TypeError(f"radius must be a number, got {type(radius).__name__}")
    r = float(radius)
    if not np.isfinite(r) or r < 0:
        raise ValueError(f"radius must be finite and >= 0, got {radius}")
    return r


def single_linkage_labels(points: torch.Tensor, radius: float) -> torch.Tensor:
    """Single-linkage labels of ``points`` ``[P, 2]`` (components of "distance <= radius"): ``[P]`` int64 on
    ``points.device``, numbered 0.. by first appearance (sklearn ``DBSCAN(eps=radius, min_samples=1)``'s)."""
    from scipy.sparse import coo_matrix  # noqa: PLC0415
    from scipy.sparse.csgraph import connected_components  # noqa: PLC0415
    from scipy.spatial import cKDTree  # noqa: PLC0415

    p = points.detach().to("cpu", torch.float64).numpy()
    n = p.shape[0]
    if n == 0:
        return torch.zeros(0, dtype=torch.int64, device=points.device)
    pairs = cKDTree(p).query_pairs(r=radius, output_type="ndarray")  # distance <= r, in float64
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_comp, labels = connected_components(graph, directed=False)
    first = np.full(n_comp, n, dtype=np.int64)
    np.minimum.at(first, labels, np.arange(n, dtype=np.int64))
    rank = np.empty(n_comp, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(n_comp, dtype=np.int64)
    return torch.from_numpy(rank[labels]).to(points.device)


def merge_endpoints(lines: Lines, radius: float = 3.0) -> Junctions:
    """:class:`Junctions` of the endpoints of ``lines`` (not modified; docs/reference.md §5.1 wireframe items
    1, 3-5), linked at distance ``<= radius`` px (DBSCAN's eps; official: 3). ``L = 0``: empty, ``J = 0``."""
    _check_lines(lines)
    r = _check_radius(radius)
    seg, sc = lines.segments, lines.scores
    n_lines = seg.shape[0]
    if n_lines == 0:
        return Junctions(junctions=seg.new_zeros(0, 2), junction_scores=sc.new_zeros(0),
                         lines_junc_idx=torch.zeros(0, 2, dtype=torch.int64, device=seg.device),
                         snapped=seg.new_zeros(0, 2, 2), line_scores=sc.clone())
    line_scores = sc / (sc.max() + 1e-8)  # LGS wireframe.py#L175-176 (not in place here)
    endpoints = seg.reshape(-1, 2)
    labels = single_linkage_labels(endpoints, r)
    n_junc = int(labels.max()) + 1
    # cluster means as the official scatter_reduce (mean, include_self=False), LGS wireframe.py#L62-79
    junctions = endpoints.new_zeros(n_junc, 2).scatter_reduce(
        0, labels[:, None].repeat(1, 2), endpoints, reduce="mean", include_self=False)
    junction_scores = line_scores.new_zeros(n_junc).scatter_reduce(
        0, labels, torch.repeat_interleave(line_scores, 2), reduce="mean", include_self=False)
    return Junctions(junctions=junctions, junction_scores=junction_scores, lines_junc_idx=labels.reshape(-1, 2),
                     snapped=junctions[labels].reshape(-1, 2, 2), line_scores=line_scores)


def _check_features(features: Features) -> None:
    if not isinstance(features, Features):
        raise TypeError(f"features must be lightgluestick.types.Features, got {type(features).__name__}")
    kp, sc, de = features.keypoints, features.scores, features.descriptors
    if not all(isinstance(t, torch.Tensor) for t in (kp, sc, de)):
        raise TypeError("Features.keypoints, scores and descriptors must be tensors")
    if kp.ndim != 2 or kp.shape[1] != 2:
        raise ValueError(f"Features.keypoints must be [N, 2], got {tuple(kp.shape)}")
    n = kp.shape[0]
    if tuple(sc.shape) != (n,):
        raise ValueError(f"Features.scores must be [{n}], got {tuple(sc.shape)}")
    if de.ndim != 2 or de.shape[0] != n:
        raise ValueError(f"Features.descriptors must be [{n}, D], got {tuple(de.shape)}")
    if not (kp.device == sc.device == de.device):
        raise ValueError("Features tensors are on different devices")


def keypoints_near_endpoints(points: torch.Tensor, segments: torch.Tensor, radius: float) -> torch.Tensor:
    """``[N]`` bool: True where a point is closer than ``radius`` (strict) to an endpoint of
    ``segments`` ``[L, 2, 2]`` (LGS ``wireframe.py#L186-194``: norm of the difference, ``<``)."""
    endpoints = segments.reshape(-1, 2).to(points.dtype)
    n, m = points.shape[0], endpoints.shape[0]
    out = torch.zeros(n, dtype=torch.bool, device=points.device)
    if n == 0 or m == 0:
        return out
    step = max(1, _BLOCK // m)
    for start in range(0, n, step):  # blocks of keypoints, bounded memory (not a per-keypoint loop)
        blk = points[start:start + step]
        d = torch.linalg.vector_norm(blk[:, None] - endpoints[None], dim=-1)
        out[start:start + step] = (d < radius).any(dim=1)
    return out


def assemble_wireframe(features: Features, lines: Lines, junctions: Junctions, junction_descriptors: torch.Tensor,
                       radius: float = 3.0, keypoint_removal_points: torch.Tensor | None = None) -> Wireframe:
    """Join junctions and keypoints into a :class:`Wireframe` (docs/reference.md §5.1 items 2, 7).

    Args:
        features: keypoints ``[N, 2]``, scores ``[N]``, descriptors ``[N, D]`` (not modified).
        lines: the detected :class:`Lines` ``[L]`` that ``junctions`` was made from.
        junctions: :func:`merge_endpoints` of ``lines``.
        junction_descriptors: ``[J, D]`` descriptors of the junctions.
        radius: keypoints with distance ``< radius`` to an ORIGINAL endpoint are dropped.
        keypoint_removal_points: ``[N, 2]`` positions for that distance instead of ``features.keypoints``
            (the official parity path uses SuperPoint's +0.5 outputs, see the front-end fixture README).
    Returns:
        :class:`Wireframe` with nodes ``[J + K, 2]`` = [junctions; kept keypoints], ``keypoint_index``
        ``[K]`` (row in ``features``), ``line_index`` ``[L]`` (row in ``lines``), and
        ``extras["keypoint_removed"]`` ``[N]`` bool.
    """
    _check_features(features)
    _check_lines(lines)
    r = _check_radius(radius)
    if not isinstance(junctions, Junctions):
        raise TypeError(f"junctions must be Junctions (from merge_endpoints), got {type(junctions).__name__}")
    kp, kps, kpd = features.keypoints, features.scores, features.descriptors
    n_lines, n_junc, dim = lines.segments.shape[0], len(junctions), kpd.shape[1]
    if tuple(junctions.lines_junc_idx.shape) != (n_lines, 2):
        raise ValueError(f"junctions were made from {junctions.lines_junc_idx.shape[0]} lines, but lines has {n_lines}")
    if tuple(junctions.junction_scores.shape) != (n_junc,):
        raise ValueError(f"junctions.junction_scores must be [{n_junc}], got {tuple(junctions.junction_scores.shape)}")
    if not isinstance(junction_descriptors, torch.Tensor):
        raise TypeError(f"junction_descriptors must be a tensor, got {type(junction_descriptors).__name__}")
    if tuple(junction_descriptors.shape) != (n_junc, dim):
        raise ValueError(f"junction_descriptors must be [J, D] = [{n_junc}, {dim}], "
                         f"got {tuple(junction_descriptors.shape)}")
    device = kp.device
    for name, t in (("lines", lines.segments), ("junctions", junctions.junctions),
                    ("junction_descriptors", junction_descriptors)):
        if t.device != device:
            raise ValueError(f"{name} is on {t.device} but the features are on {device}")
    if (features.image_size is not None and lines.image_size is not None
            and tuple(features.image_size) != tuple(lines.image_size)):
        raise ValueError(f"features.image_size {features.image_size} != lines.image_size {lines.image_size}")
    image_size = features.image_size if features.image_size is not None else lines.image_size

    probe = kp
    if keypoint_removal_points is not None:
        if not isinstance(keypoint_removal_points, torch.Tensor):
            raise TypeError("keypoint_removal_points must be a tensor [N, 2]")
        if tuple(keypoint_removal_points.shape) != tuple(kp.shape):
            raise ValueError(f"keypoint_removal_points must be [N, 2] = {tuple(kp.shape)}, "
                             f"got {tuple(keypoint_removal_points.shape)}")
        probe = keypoint_removal_points.to(device)
    removed = keypoints_near_endpoints(probe, lines.segments, r)
    keep = torch.nonzero(~removed).reshape(-1)

    return Wireframe(
        nodes=torch.cat([junctions.junctions.to(kp.dtype), kp[keep]], dim=0),
        node_scores=torch.cat([junctions.junction_scores.to(kps.dtype), kps[keep]], dim=0),
        node_descriptors=torch.cat([junction_descriptors.to(kpd.dtype), kpd[keep]], dim=0),
        num_junctions=n_junc, lines=junctions.snapped.clone(), lines_junc_idx=junctions.lines_junc_idx.clone(),
        line_scores=junctions.line_scores.clone(), orig_lines=lines.segments.clone(),
        line_index=torch.arange(n_lines, dtype=torch.int64, device=device), keypoint_index=keep.to(torch.int64),
        image_size=image_size, extras={"keypoint_removed": removed})


def build_wireframe(features: Features, lines: Lines, describe: Callable[[torch.Tensor], torch.Tensor],
                    radius: float = 3.0, keypoint_removal_points: torch.Tensor | None = None) -> Wireframe:
    """:func:`merge_endpoints` + ``describe(junctions [J, 2]) -> [J, D]`` (the features' ``D``; not called
    when ``J = 0``) + :func:`assemble_wireframe`."""
    if not callable(describe):
        raise TypeError("describe must be callable (junctions [J, 2] -> descriptors [J, D]), "
                        f"got {type(describe).__name__}")
    _check_features(features)
    junctions = merge_endpoints(lines, radius)
    desc = (describe(junctions.junctions.clone()) if len(junctions)
            else features.descriptors.new_zeros(0, features.descriptors.shape[1]))
    return assemble_wireframe(features, lines, junctions, desc, radius, keypoint_removal_points)
