"""Keypoint budgets drawn per training batch (training at inference conditions).

The front-end (and the cache) keeps ``max_keypoints`` keypoints per view, the largest budget. Each
training batch draws one budget ``k`` uniform in ``max_keypoints_range = [lo, hi]`` (:func:`batch_budget`,
a pure function of the run's seed and the step, so a resumed run draws the same budgets) and every pair
keeps its junctions and its ``k`` highest-scoring keypoints (:func:`apply_keypoint_budget`). One budget
per batch keeps the batch rectangular; the point labels are recomputed on the kept nodes (a keypoint
whose match was dropped may now be unmatched, docs/reference.md §2.1).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

__all__ = ["batch_budget", "apply_keypoint_budget", "check_cache_budget", "NODE_KEYS"]

#: per-node batch keys (``{key}{i}``, node axis 1) that the budget selects rows of
NODE_KEYS = ("keypoints", "keypoint_scores", "descriptors", "keypoint_mask")


def batch_budget(seed: int, step: int, lo: int, hi: int) -> int:
    """The keypoint budget of training step ``step``: uniform in ``lo..hi`` (both included), seeded by
    ``(seed, step)`` only."""
    for name, v in (("seed", seed), ("step", step), ("lo", lo), ("hi", hi)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    if not 0 < lo <= hi:
        raise ValueError(f"need 0 < lo <= hi, got {lo}, {hi}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(step), 0xB06E7]))
    return int(rng.integers(int(lo), int(hi) + 1))


def apply_keypoint_budget(batch: Mapping[str, Any], budget: int) -> dict[str, Any]:
    """``batch`` with at most ``budget`` keypoints per view (a new dict; the input is not modified).

    Each pair keeps all its junction rows (``row < num_junctions{i}``: lines index them, they stay at
    their indices) and its ``budget`` keypoints of highest ``keypoint_scores{i}`` (ties: the lower
    row); kept rows are packed stably to the front, the node axis is cut to the largest kept count,
    and ``gt_matches{i}`` / ``gt_assignment`` are recomputed from ``H_0to1`` on the kept nodes (§2.1,
    3 / 5 px). Lines and their labels are unchanged.

    Args:
        batch: a collated training batch: ``keypoints{i}`` ``[B, N, 2]``, ``keypoint_scores{i}`` ``[B, N]``,
            ``descriptors{i}`` ``[B, N, D]``, ``keypoint_mask{i}`` ``[B, N]``, ``num_junctions{i}`` ``[B]``,
            ``H_0to1`` ``[B, 3, 3]``.
        budget: keypoints per view (junctions not counted), > 0.
    """
    from ..gt import gt_point_matches_homography

    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
        raise ValueError(f"budget must be a positive integer, got {budget!r}")
    need = [f"{k}{i}" for k in NODE_KEYS + ("num_junctions",) for i in (0, 1)] + ["H_0to1"]
    missing = [k for k in need if k not in batch]
    if missing:
        raise KeyError(f"a keypoint budget needs the batch keys {missing}")
    out = dict(batch)
    for i in (0, 1):
        mask = batch[f"keypoint_mask{i}"].bool()
        B, N = mask.shape
        dev = mask.device
        rows = torch.arange(N, device=dev)[None]
        junction = (rows < batch[f"num_junctions{i}"].to(dev).reshape(B, 1)) & mask
        candidate = mask & ~junction
        score = batch[f"keypoint_scores{i}"].float().masked_fill(~candidate, float("-inf"))
        order = torch.sort(score, dim=1, descending=True, stable=True).indices
        rank = torch.empty_like(order)
        rank.scatter_(1, order, rows.expand(B, N).contiguous())
        keep = junction | (candidate & (rank < int(budget)))
        pack = torch.sort((~keep).to(torch.int8), dim=1, stable=True).indices  # kept first, in row order
        n = max(int(keep.sum(1).max()) if keep.numel() else 0, 1)
        pack = pack[:, :n]
        kept = keep.gather(1, pack)
        for key in NODE_KEYS:
            t = batch[f"{key}{i}"]
            idx = pack.reshape(B, n, *([1] * (t.ndim - 2))).expand(B, n, *t.shape[2:])
            sel = t.gather(1, idx)
            out[f"{key}{i}"] = sel.masked_fill(~kept.reshape(B, n, *([1] * (t.ndim - 2))), 0)  # padding as the cache's
        out[f"keypoint_mask{i}"] = kept
    gt = gt_point_matches_homography(out["keypoints0"], out["keypoints1"], out["H_0to1"].float(),
                                     mask0=out["keypoint_mask0"], mask1=out["keypoint_mask1"])
    out["gt_matches0"], out["gt_matches1"], out["gt_assignment"] = gt["matches0"], gt["matches1"], gt["assignment"]
    return out


def check_cache_budget(dataset: Any, hi: int) -> None:
    """Raise ``ValueError`` when a feature cache (a :class:`~lightgluestick_lab.train.cache.CachedPairs`, whose
    ``config`` records the export's ``max_keypoints``) holds fewer keypoints per view than the largest
    budget ``hi``; datasets without such a record are not checked."""
    config = getattr(dataset, "config", None)
    if not isinstance(config, Mapping) or "max_keypoints" not in config:
        return
    have = int(config["max_keypoints"])
    if have < int(hi):
        where = getattr(dataset, "path", "the cache")
        raise ValueError(f"feature cache '{where}' holds {have} keypoints per view but max_keypoints_range "
                         f"reaches {hi}: export it again with max_keypoints={hi}")
