"""Training examples (layer 6): one pair's two wireframes padded to fixed sizes, with ground truth.

Every view is padded so that batches stack: ``n_nodes`` node slots (junctions first, then keypoints;
default ``2 * max_lines + max_keypoints``, the reference's 500 + 512, docs/reference.md §1.3) and ``n_lines``
line slots, with masks ``keypoint_mask*`` / ``line_mask*`` (True = real). The reference fills its slots
with random points instead; here padded slots are masked out of the matcher and labelled IGNORE (-2) by
the GT (§2.1, §2.2 with masks). :func:`collate` batches examples (trimmed to the largest real counts).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from lightgluestick.types import Wireframe

VIEW_KEYS = ("keypoints", "keypoint_scores", "descriptors", "keypoint_mask", "lines", "lines_junc_idx",
             "line_scores", "line_mask")


def default_n_nodes(max_keypoints: int, max_lines: int) -> int:
    """Node slots per view: every junction slot (two per line) plus every keypoint (§1.3)."""
    return 2 * int(max_lines) + int(max_keypoints)


def pad_wireframe(wf: Wireframe, n_nodes: int, n_lines: int) -> dict[str, torch.Tensor]:
    """One view padded to fixed sizes (new tensors on the wireframe's device; the input is not modified).

    Keypoint rows beyond ``n_nodes`` (the lowest keypoints, never junctions) and lines beyond ``n_lines``
    (the lowest-ranked) are dropped. Raises ``ValueError`` when the junctions alone exceed ``n_nodes``.

    Returns:
        ``keypoints [N, 2]``, ``keypoint_scores [N]``, ``descriptors [N, D]``, ``keypoint_mask [N]``,
        ``lines [L, 2, 2]``, ``lines_junc_idx [L, 2]`` int64 (0 for padding), ``line_scores [L]``,
        ``line_mask [L]``, ``num_junctions`` (0-d int64), ``image_size [2]`` ``(W, H)``.
    """
    if not isinstance(wf, Wireframe):
        raise TypeError(f"expected a Wireframe, got {type(wf).__name__}")
    J = int(wf.num_junctions)
    if J > n_nodes:
        raise ValueError(f"{J} junctions do not fit in {n_nodes} node slots: raise n_nodes "
                         f"(>= 2 * max_lines + max_keypoints)")
    dev = wf.nodes.device
    k = min(wf.num_nodes, n_nodes)
    nl = min(wf.num_lines, n_lines)
    D = int(wf.node_descriptors.shape[-1])
    out = {
        "keypoints": torch.zeros(n_nodes, 2, device=dev),
        "keypoint_scores": torch.zeros(n_nodes, device=dev),
        "descriptors": torch.zeros(n_nodes, D, device=dev),
        "keypoint_mask": torch.zeros(n_nodes, dtype=torch.bool, device=dev),
        "lines": torch.zeros(n_lines, 2, 2, device=dev),
        "lines_junc_idx": torch.zeros(n_lines, 2, dtype=torch.long, device=dev),
        "line_scores": torch.zeros(n_lines, device=dev),
        "line_mask": torch.zeros(n_lines, dtype=torch.bool, device=dev),
    }
    out["keypoints"][:k] = wf.nodes[:k].float()
    out["keypoint_scores"][:k] = wf.node_scores[:k].float()
    out["descriptors"][:k] = wf.node_descriptors[:k].float()
    out["keypoint_mask"][:k] = True
    out["lines"][:nl] = wf.lines[:nl].float()
    out["lines_junc_idx"][:nl] = wf.lines_junc_idx[:nl].long()
    out["line_scores"][:nl] = wf.line_scores[:nl].float()
    out["line_mask"][:nl] = True
    out["num_junctions"] = torch.tensor(J, dtype=torch.long)
    out["image_size"] = torch.tensor([float(wf.image_size[0]), float(wf.image_size[1])])
    return out


def add_ground_truth(ex: dict[str, torch.Tensor], pos_th: float = 3.0, neg_th: float = 5.0) -> dict[str, torch.Tensor]:
    """GT labels of one padded pair (unbatched ``ex`` from :func:`make_example`), returned as a new dict.

    Points: §2.1 on all node slots (3 / 5 px), lines: §2.2 on the snapped lines; padded slots are IGNORE.
    """
    from ..gt import gt_line_matches_homography, gt_point_matches_homography

    H = ex["H_0to1"][None].float()
    p = gt_point_matches_homography(ex["keypoints0"][None], ex["keypoints1"][None], H, pos_th, neg_th,
                                    mask0=ex["keypoint_mask0"][None], mask1=ex["keypoint_mask1"][None])
    ln = gt_line_matches_homography(ex["lines0"][None], ex["lines1"][None], H,
                                    ex["image_size0"][None], ex["image_size1"][None],
                                    valid0=ex["line_mask0"][None], valid1=ex["line_mask1"][None])
    out = dict(ex)
    out["gt_matches0"], out["gt_matches1"] = p["matches0"][0], p["matches1"][0]
    out["gt_assignment"] = p["assignment"][0]
    out["gt_line_matches0"], out["gt_line_matches1"] = ln["line_matches0"][0], ln["line_matches1"][0]
    out["gt_line_assignment"] = ln["line_assignment"][0]
    return out


def make_example(wf0: Wireframe, wf1: Wireframe, H_0to1: torch.Tensor, n_nodes: int, n_lines: int,
                 with_gt: bool = True) -> dict[str, torch.Tensor]:
    """A training example (one pair, unbatched; the matcher's input keys plus GT) from two wireframes."""
    ex: dict[str, Any] = {}
    for i, wf in enumerate((wf0, wf1)):
        v = pad_wireframe(wf, n_nodes, n_lines)
        for key in VIEW_KEYS:
            ex[f"{key}{i}"] = v[key]
        ex[f"num_junctions{i}"] = v["num_junctions"]
        ex[f"image_size{i}"] = v["image_size"].to(v["keypoints"].device)
    ex["H_0to1"] = torch.as_tensor(H_0to1, dtype=torch.float32).to(wf0.nodes.device).clone()
    return add_ground_truth(ex) if with_gt else ex


def assignment_from_labels(m0: torch.Tensor, n1: int) -> torch.Tensor:
    """``[m, n]`` bool with ``A[i, m0[i]] = True`` for the labels ``>= 0``."""
    A = torch.zeros(m0.shape[0], n1, dtype=torch.bool)
    rows = torch.nonzero(m0 >= 0).squeeze(1)
    A[rows, m0[rows]] = True
    return A


_NODE_AXIS = {"keypoints": 0, "keypoint_scores": 0, "descriptors": 0, "keypoint_mask": 0, "gt_matches": 0,
              "trunk_states": 0}
_LINE_AXIS = {"lines": 0, "lines_junc_idx": 0, "line_scores": 0, "line_mask": 0, "gt_line_matches": 0}


def trim_batch(batch: dict[str, Any]) -> dict[str, Any]:
    """Cut the padded tail that no pair of the batch uses (real slots are a prefix, see :func:`pad_wireframe`).

    The fixed slot counts keep every batch stackable; most slots are padding (junction slots are reserved
    for two per line but merged endpoints share them), and the matcher's cost grows with the slot count.
    Masked slots do not change the result, so trimming changes only the cost. Returns a new dict.
    """
    out = dict(batch)
    for i in (0, 1):
        if f"keypoint_mask{i}" in batch:
            n = int(batch[f"keypoint_mask{i}"].sum(1).max()) if batch[f"keypoint_mask{i}"].numel() else 0
            n = max(n, 1)
            for base in _NODE_AXIS:
                if f"{base}{i}" in out:
                    out[f"{base}{i}"] = out[f"{base}{i}"][:, :n]
            if "gt_assignment" in out:
                out["gt_assignment"] = out["gt_assignment"][:, :n] if i == 0 else out["gt_assignment"][:, :, :n]
        if f"line_mask{i}" in batch:
            nl = int(batch[f"line_mask{i}"].sum(1).max()) if batch[f"line_mask{i}"].numel() else 0
            for base in _LINE_AXIS:
                if f"{base}{i}" in out:
                    out[f"{base}{i}"] = out[f"{base}{i}"][:, :nl]
            if "gt_line_assignment" in out:
                a = out["gt_line_assignment"]
                out["gt_line_assignment"] = a[:, :nl] if i == 0 else a[:, :, :nl]
    return out


def collate(items: Sequence[dict[str, Any]], trim: bool = True) -> dict[str, Any]:
    """Stack examples into a batch and add the matcher's ``view{i}``.

    With ``trim`` (default) the slots that no pair of the batch uses are cut (:func:`trim_batch`).
    """
    if not items:
        raise ValueError("cannot collate an empty list of examples")
    batch: dict[str, Any] = {}
    for key in items[0]:
        vals = [it[key] for it in items]
        if isinstance(vals[0], torch.Tensor):
            batch[key] = torch.stack(vals, 0)
        else:
            batch[key] = vals
    for i in (0, 1):
        if f"image_size{i}" in batch:
            batch[f"view{i}"] = {"image_size": batch[f"image_size{i}"]}
    return trim_batch(batch) if trim else batch


def to_device(batch: dict[str, Any], device: str | torch.device, non_blocking: bool = False) -> dict[str, Any]:
    """Move every tensor of a (nested) batch to ``device``."""
    out = {}
    for k, v in batch.items():
        if isinstance(v, torch.Tensor):
            out[k] = v.to(device, non_blocking=non_blocking)
        elif isinstance(v, dict):
            out[k] = to_device(v, device, non_blocking)
        else:
            out[k] = v
    return out




__all__ = ["VIEW_KEYS", "default_n_nodes", "pad_wireframe", "add_ground_truth", "make_example",
           "assignment_from_labels", "trim_batch", "collate", "to_device"]
