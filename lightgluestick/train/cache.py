"""Feature cache for training (``lightgluestick train export``).

The front-end is frozen during training and costs more than the matcher on a CPU, so the wireframe
of both views of a fixed, seeded set of pairs is computed once (``Pipeline.extract``) and stored in
an HDF5 file with the ground truth. Every view is padded to fixed sizes so that batches stack:
``n_nodes`` node slots (junctions first, then keypoints; default ``2 * max_lines + max_keypoints``, the
reference's 500 + 512, §1.3) and ``n_lines`` line slots, with masks ``keypoint_mask*`` / ``line_mask*``
(True = real). The reference fills its slots with random points instead; here padded slots are
masked out of the matcher and labelled IGNORE (-2) by the GT (§2.1, §2.2 with masks).

File layout (``P`` pairs, ``N`` node slots, ``L`` line slots, ``D`` descriptor channels), one row per pair:

=============================  ==============  ====================================================
dataset                        shape           dtype
=============================  ==============  ====================================================
``keypoints{i}``               [P, N, 2]       float32, (x, y) px of view i
``keypoint_scores{i}``         [P, N]          float32
``descriptors{i}``             [P, N, D]       float16 (default) or float32
``keypoint_mask{i}``           [P, N]          bool
``num_junctions{i}``           [P]             int32
``lines{i}``                   [P, L, 2, 2]    float32, snapped segments
``lines_junc_idx{i}``          [P, L, 2]       int32
``line_scores{i}``             [P, L]          float32
``line_mask{i}``               [P, L]          bool
``image_size{i}``              [P, 2]          float32, (W, H)
``H_0to1``                     [P, 3, 3]       float32
``gt_matches{i}``              [P, N]          int16 (index, -1 unmatched, -2 ignore)
``gt_line_matches{i}``         [P, L]          int16
``source``, ``done``           [P]             int32 image index, bool row written
=============================  ==============  ====================================================

``attrs["config"]`` holds the JSON of everything that produced the file.

Crash safety (HDF5 files being written are not: a killed writer can leave rows marked ``done`` whose
data never left HDF5's caches, or a file HDF5 cannot open). An export stores each finished pair on its
own, in ``<out>.rows/row_<k>.npz`` (the row's arrays in the stored dtypes plus the settings JSON),
written to a temporary name, fsynced and renamed, so that a row file exists only once it is complete.
``out`` itself is written only when every pair is done: into a temporary file, fsynced, renamed onto
``out``, after which the row folder is removed (for a moment the disk holds the rows twice). Sharded
exports (``--workers``) write row files from every worker. A rerun with the same settings after a kill
at any moment keeps the finished rows and does the rest; the result equals an uninterrupted export.
On a rerun:

* an existing ``out`` with the same settings is checked row by row (:func:`invalid_rows`); rows marked
  done but invalid (left by older versions) are exported again, with a :class:`CacheWarning`;
* temporary files of a killed writer are removed; a damaged row file is removed and redone (warning);
* ``<out>.part<k>.h5`` of older sharded exports give their valid finished rows; one that HDF5 cannot
  read (its writer was killed) is removed with a warning and its pairs are redone;
* a cache, row folder or part file made with other settings, and an ``out`` that cannot be read, are
  errors naming the file (or folder) to remove (removed instead with ``overwrite``).

:class:`CachedPairs` checks the rows it reads and names the file and the row of invalid data.
"""

from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Union

import numpy as np
import torch
from torch.utils.data import Dataset

from ..paths import fsync_dir, replace_durably
from ..types import Wireframe


__all__ = ["make_pipeline", "pad_wireframe", "make_example", "add_ground_truth", "collate", "export_cache", "CachedPairs",
           "default_n_nodes", "OnlineExamples", "invalid_rows", "rows_dir", "CacheWarning"]

VIEW_KEYS = ("keypoints", "keypoint_scores", "descriptors", "keypoint_mask", "lines", "lines_junc_idx",
             "line_scores", "line_mask")


def default_n_nodes(max_keypoints: int, max_lines: int) -> int:
    """Node slots per view: every junction slot (two per line) plus every keypoint (§1.3)."""
    return 2 * int(max_lines) + int(max_keypoints)


def pad_wireframe(wf: Wireframe, n_nodes: int, n_lines: int) -> Dict[str, torch.Tensor]:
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


def add_ground_truth(ex: Dict[str, torch.Tensor], pos_th: float = 3.0, neg_th: float = 5.0) -> Dict[str, torch.Tensor]:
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
                 with_gt: bool = True) -> Dict[str, torch.Tensor]:
    """A training example (one pair, unbatched; the matcher's input keys plus GT) from two wireframes."""
    ex: Dict[str, Any] = {}
    for i, wf in enumerate((wf0, wf1)):
        v = pad_wireframe(wf, n_nodes, n_lines)
        for key in VIEW_KEYS:
            ex[f"{key}{i}"] = v[key]
        ex[f"num_junctions{i}"] = v["num_junctions"]
        ex[f"image_size{i}"] = v["image_size"].to(v["keypoints"].device)
    ex["H_0to1"] = torch.as_tensor(H_0to1, dtype=torch.float32).to(wf0.nodes.device).clone()
    return add_ground_truth(ex) if with_gt else ex


def _assignment_from_labels(m0: torch.Tensor, n1: int) -> torch.Tensor:
    """``[m, n]`` bool with ``A[i, m0[i]] = True`` for the labels ``>= 0``."""
    A = torch.zeros(m0.shape[0], n1, dtype=torch.bool)
    rows = torch.nonzero(m0 >= 0).squeeze(1)
    A[rows, m0[rows]] = True
    return A


_NODE_AXIS = {"keypoints": 0, "keypoint_scores": 0, "descriptors": 0, "keypoint_mask": 0, "gt_matches": 0}
_LINE_AXIS = {"lines": 0, "lines_junc_idx": 0, "line_scores": 0, "line_mask": 0, "gt_line_matches": 0}


def trim_batch(batch: Dict[str, Any]) -> Dict[str, Any]:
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


def collate(items: Sequence[Dict[str, Any]], trim: bool = True) -> Dict[str, Any]:
    """Stack examples into a batch and add the matcher's ``view{i}``.

    With ``trim`` (default) the slots that no pair of the batch uses are cut (:func:`trim_batch`).
    """
    if not items:
        raise ValueError("cannot collate an empty list of examples")
    batch: Dict[str, Any] = {}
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


def to_device(batch: Dict[str, Any], device: Union[str, torch.device], non_blocking: bool = False) -> Dict[str, Any]:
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


# ------------------------------------------------------------------------------------------------- checks
class CacheWarning(UserWarning):
    """Work of an interrupted export that could not be used (it is done again); the CLI prints it on one line."""


def _prefix_mask(mask: np.ndarray) -> np.ndarray:
    """``[B]`` True where the True entries of ``mask [B, N]`` are exactly its first ``sum`` slots."""
    n = mask.sum(1)
    return (mask == (np.arange(mask.shape[1])[None] < n[:, None])).all(1)


def _not_mutual(m0: np.ndarray, m1: np.ndarray, valid1: np.ndarray) -> np.ndarray:
    """``[B]`` True where a label ``m0[b, j] >= 0`` points at a padded slot of view 1 or is not returned by
    ``m1`` (``m1[b, m0[b, j]] != j``). ``m0 [B, N0]``, ``m1``/``valid1 [B, N1]``."""
    pos = m0 >= 0
    idx = np.where(pos, m0, 0).astype(np.int64)
    if m1.shape[1] == 0:
        return pos.any(1)
    idx = np.minimum(idx, m1.shape[1] - 1)
    back = np.take_along_axis(m1.astype(np.int64), idx, 1)
    ok = np.take_along_axis(valid1, idx, 1) & (back == np.arange(m0.shape[1])[None])
    return (pos & ~ok).any(1)


def invalid_rows(block: Dict[str, np.ndarray]) -> Dict[int, str]:
    """Rows of a block of cache rows whose content cannot come from an export (e.g. never written: zeros).

    ``block`` maps dataset names (any subset of the module docstring's table) to arrays with a leading
    row axis ``[B, ...]``; only the keys given are checked. Returns ``{row in block: first reason}``.

    Checks: ``image_size{i}`` finite and > 0; ``H_0to1`` finite with a non-zero determinant; masks are a
    prefix of the slots; ``0 <= num_junctions{i} <= #keypoint slots``; real lines end at junction rows
    (``lines_junc_idx``) whose keypoints are their endpoints; real slots are finite and not all zero
    (keypoints, scores, descriptors, lines); GT labels are -2 (IGNORE) on padded slots, in range and
    mutual between the views. ``source`` cannot be checked (0 is a valid image).
    """
    if not block:
        return {}
    B = len(next(iter(block.values())))
    bad: Dict[int, str] = {}

    def flag(rows: np.ndarray, why: str) -> None:
        for b in np.nonzero(rows)[0]:
            bad.setdefault(int(b), why)

    H = block.get("H_0to1")
    if H is not None:
        H = H.astype(np.float64).reshape(B, 3, 3)
        finite = np.isfinite(H).all((1, 2))
        det = np.linalg.det(np.where(finite[:, None, None], H, 0.0))
        flag(~finite | ~(np.abs(det) > 0), "H_0to1 is not a finite invertible 3x3 matrix")
    for i in (0, 1):
        size = block.get(f"image_size{i}")
        if size is not None:
            flag(~(np.isfinite(size) & (size > 0)).reshape(B, -1).all(1),
                 f"image_size{i} is not finite and positive")
        m = block.get(f"keypoint_mask{i}")
        lm = block.get(f"line_mask{i}")
        nj = block.get(f"num_junctions{i}")
        if m is not None:
            n = m.sum(1)
            flag(~_prefix_mask(m), f"keypoint_mask{i} is not a prefix of the node slots")
            if nj is not None:
                flag((nj < 0) | (nj > n), f"num_junctions{i} is not in [0, number of real node slots]")
            for key in ("keypoints", "descriptors"):
                a = block.get(f"{key}{i}")
                if a is not None:
                    a = a.reshape(B, m.shape[1], -1)
                    flag(~np.isfinite(a).all((1, 2)), f"{key}{i} is not finite")
                    # a real slot of zeros is possible, all of them zero is a row never written
                    some = ((a != 0).any(2) & m).any(1)
                    flag((n > (1 if key == "keypoints" else 0)) & ~some, f"{key}{i} are zero on every real slot")
            s = block.get(f"keypoint_scores{i}")
            if s is not None:
                flag(~np.isfinite(s).all(1), f"keypoint_scores{i} is not finite")
                flag((n > 0) & ~((s != 0) & m).any(1), f"keypoint_scores{i} are zero on every real slot")
            g = block.get(f"gt_matches{i}")
            if g is not None:
                flag(((g != -2) & ~m).any(1), f"gt_matches{i} is not IGNORE (-2) on padded slots")
                flag(((g < -2) | (g >= g.shape[1])).any(1), f"gt_matches{i} is out of range")
        if lm is not None:
            nl = lm.sum(1)
            flag(~_prefix_mask(lm), f"line_mask{i} is not a prefix of the line slots")
            ji = block.get(f"lines_junc_idx{i}")
            if ji is not None and nj is not None:
                out = ((ji < 0) | (ji >= nj.reshape(B, 1, 1))).any(2) & lm
                flag(out.any(1), f"lines_junc_idx{i} points outside the junctions")
            ln = block.get(f"lines{i}")
            if ln is not None:
                ln = ln.reshape(B, lm.shape[1], -1)
                flag(~np.isfinite(ln).all((1, 2)), f"lines{i} is not finite")
                flag((nl > 0) & ~((ln != 0).any(2) & lm).any(1), f"lines{i} are zero on every real slot")
                kp = block.get(f"keypoints{i}")
                if ji is not None and kp is not None and kp.shape[1] > 0:  # lines are snapped to their junctions
                    idx = np.clip(ji.reshape(B, -1, 1).astype(np.int64), 0, kp.shape[1] - 1)
                    ends = np.take_along_axis(kp.reshape(B, -1, 2), idx, 1).reshape(ln.shape)
                    off = (np.abs(ends - ln) > 1e-3).any(2) & lm
                    flag(off.any(1), f"lines{i} do not end at their junctions (lines_junc_idx{i}, keypoints{i})")
            s = block.get(f"line_scores{i}")
            if s is not None:
                flag(~np.isfinite(s).all(1), f"line_scores{i} is not finite")
                flag((nl > 0) & ~((s != 0) & lm).any(1), f"line_scores{i} are zero on every real slot")
            g = block.get(f"gt_line_matches{i}")
            if g is not None:
                flag(((g != -2) & ~lm).any(1), f"gt_line_matches{i} is not IGNORE (-2) on padded slots")
                flag(((g < -2) | (g >= g.shape[1])).any(1), f"gt_line_matches{i} is out of range")
    for base, mask in (("gt_matches", "keypoint_mask"), ("gt_line_matches", "line_mask")):
        keys = [f"{base}0", f"{base}1", f"{mask}0", f"{mask}1"]
        if all(k in block for k in keys):
            m0, m1, v0, v1 = (block[k] for k in keys)
            flag(_not_mutual(m0, m1, v1) | _not_mutual(m1, m0, v0), f"{base}0 and {base}1 are not mutual")
    return dict(sorted(bad.items()))


def _describe(bad: Dict[int, str], limit: int = 8) -> str:
    """``rows 3, 7 (image_size0 is not finite and positive)``: the rows and the reason of the first."""
    rows = list(bad)
    shown = ", ".join(str(r) for r in rows[:limit]) + (f", ... ({len(rows)} rows)" if len(rows) > limit else "")
    return f"row{'s' if len(rows) > 1 else ''} {shown} ({bad[rows[0]]})"


# ------------------------------------------------------------------------------------------------- export
def _specs(P: int, N: int, L: int, D: int, desc_dtype) -> Dict[str, tuple]:
    s = {}
    for i in (0, 1):
        s[f"keypoints{i}"] = ((P, N, 2), np.float32)
        s[f"keypoint_scores{i}"] = ((P, N), np.float32)
        s[f"descriptors{i}"] = ((P, N, D), desc_dtype)
        s[f"keypoint_mask{i}"] = ((P, N), np.bool_)
        s[f"num_junctions{i}"] = ((P,), np.int32)
        s[f"lines{i}"] = ((P, L, 2, 2), np.float32)
        s[f"lines_junc_idx{i}"] = ((P, L, 2), np.int32)
        s[f"line_scores{i}"] = ((P, L), np.float32)
        s[f"line_mask{i}"] = ((P, L), np.bool_)
        s[f"image_size{i}"] = ((P, 2), np.float32)
        s[f"gt_matches{i}"] = ((P, N), np.int16)
        s[f"gt_line_matches{i}"] = ((P, L), np.int16)
    s["H_0to1"] = ((P, 3, 3), np.float32)
    s["source"] = ((P,), np.int32)
    s["done"] = ((P,), np.bool_)
    return s


def _config_json(n_pairs: int, n_nodes: int, n_lines: int, half_descriptors: bool,
                 settings: Optional[Dict[str, Any]]) -> str:
    """The JSON stored in ``attrs["config"]``: what a resumed export must match."""
    config = {"n_pairs": int(n_pairs), "n_nodes": int(n_nodes), "n_lines": int(n_lines),
              "half_descriptors": bool(half_descriptors), **(settings or {})}
    return json.dumps(config, sort_keys=True)


FORMAT = "lightgluestick-train-cache-v1"
_ROW_RE = re.compile(r"row_(\d+)\.npz")


def rows_dir(path: Union[str, os.PathLike]) -> Path:
    """The folder ``<path>.rows`` where an export keeps its finished rows until the cache is complete."""
    path = Path(path)
    return path.with_name(path.name + ".rows")


def _row_name(k: int) -> str:
    return f"row_{k:07d}.npz"


def _row_file(path: Path, k: int) -> Path:
    """The row file of pair ``k`` of the cache ``path``."""
    return rows_dir(path) / _row_name(k)


def _row_arrays(ex: Dict[str, torch.Tensor], source: int, specs: Dict[str, tuple]) -> Dict[str, np.ndarray]:
    """One row (the shapes of ``specs`` without the row axis) in the stored dtypes."""
    row = {name: ex[name].detach().cpu().numpy().astype(dt) for name, (_, dt) in specs.items()
           if name not in ("source", "done")}
    row["source"] = np.asarray(source, dtype=np.int32)
    return row


def _write_row(folder: Path, k: int, row: Dict[str, np.ndarray], config_json: str) -> Path:
    """Store row ``k`` durably as ``row_<k>.npz``: written to a temporary name, fsynced, then renamed, so
    the file either does not exist or holds the whole row (a kill at any moment cannot leave half a row)."""
    final = folder / _row_name(k)
    tmp = folder / f".{final.name}.tmp{os.getpid()}"
    with open(tmp, "wb") as fh:
        np.savez(fh, __config__=np.array(config_json), **row)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, final)
    fsync_dir(folder)
    return final


class _BadRow(Exception):
    pass


class _OtherSettings(Exception):
    pass


def _read_row(file: Path, config_json: str, specs: Dict[str, tuple]) -> Dict[str, np.ndarray]:
    """A row file, checked: same settings (else ``_OtherSettings``), every dataset with its shape and dtype
    and a valid content (else ``_BadRow``)."""
    import zipfile

    try:
        with np.load(file, allow_pickle=False) as z:
            if "__config__" not in z.files:
                raise _BadRow("no settings in the file")
            if str(z["__config__"]) != config_json:
                raise _OtherSettings()
            row = {n: z[n] for n in z.files if n != "__config__"}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise _BadRow(f"unreadable: {exc}") from None
    want = {n for n in specs if n != "done"}
    if set(row) != want:
        raise _BadRow(f"datasets {sorted(set(row) ^ want)} missing or unexpected")
    for name, a in row.items():
        shape, dt = specs[name]
        if name.startswith("descriptors"):
            ok = a.ndim == 2 and a.shape[0] == shape[1] and a.dtype == dt
        else:
            ok = a.shape == tuple(shape[1:]) and a.dtype == dt
        if not ok:
            raise _BadRow(f"'{name}' has shape {a.shape} {a.dtype}, expected {tuple(shape[1:])} {np.dtype(dt)}")
    bad = invalid_rows({n: a[None] for n, a in row.items()})
    if bad:
        raise _BadRow(bad[0])
    return row


class _Plan:
    """What an export finds on disk: ``have [P]`` the valid rows of the cache file, ``rows`` the finished row
    files ``{row: file}``."""

    def __init__(self, P: int):
        self.have = np.zeros(P, dtype=bool)
        self.rows: Dict[int, Path] = {}

    def covered(self) -> np.ndarray:
        c = self.have.copy()
        c[list(self.rows)] = True
        return c


def _check_cache(path: Path, config_json: str, overwrite: bool, plan: _Plan) -> None:
    """Fill ``plan.have`` from an existing cache with the same settings; remove one with other settings when
    ``overwrite``, else raise naming it. Rows marked done whose content is invalid (an export killed before
    their data reached the file) are warned about and left to be exported again."""
    import h5py

    if not path.exists():
        return
    try:
        with h5py.File(path, "r") as f:
            same = f.attrs.get("config") == config_json
            if same and "done" in f:
                done = f["done"][:].astype(bool)
                if len(done) != len(plan.have):
                    same = False
                else:  # check every row marked done (older exports marked rows before writing them)
                    names = [n for n in f if n not in ("done", "source")]
                    have = done.copy()
                    bad: Dict[int, str] = {}
                    for a in range(0, len(done), 256):
                        b = min(a + 256, len(done))
                        if not done[a:b].any():
                            continue
                        block = {n: f[n][a:b] for n in names}
                        for r, why in invalid_rows(block).items():
                            if done[a + r]:
                                bad[a + r] = why
                    if bad:
                        have[list(bad)] = False
                        warnings.warn(f"'{path}': invalid data in {_describe(bad)}, marked done by an "
                                      f"interrupted export: exporting them again", CacheWarning, stacklevel=3)
                    plan.have = have
    except OSError as exc:
        if not overwrite:
            raise ValueError(f"'{path}' cannot be read ({str(exc).splitlines()[0]}; a killed export can leave such "
                             f"a file): remove it or pass overwrite") from None
        path.unlink()
        return
    if not same:
        if not overwrite:
            raise ValueError(f"'{path}' exists and was made with other settings (or is not a cache); "
                             f"remove it or pass overwrite")
        path.unlink()


def _scan_rows(path: Path, config_json: str, specs: Dict[str, tuple], overwrite: bool, plan: _Plan) -> None:
    """Fill ``plan.rows`` with the finished row files of ``<path>.rows``. Temporary files of a killed writer
    are removed; a damaged row file is warned about, removed and exported again; rows made with other
    settings are an error naming the folder (removed when ``overwrite``)."""
    import shutil

    folder = rows_dir(path)
    if not folder.is_dir():
        return
    damaged: List[str] = []
    for file in sorted(folder.iterdir()):
        if file.name.startswith("."):  # .row_*.tmp<pid>, .merge.h5.tmp<pid>: a writer killed before its rename
            file.unlink()
            continue
        m = _ROW_RE.fullmatch(file.name)
        if m is None or int(m.group(1)) >= len(plan.have):
            continue  # not a row of this export: ignored (the folder goes with the finished cache)
        try:
            _read_row(file, config_json, specs)
        except _OtherSettings:
            if not overwrite:
                raise ValueError(f"'{folder}' holds rows of an export with other settings (e.g. '{file.name}'): "
                                 f"remove that folder or pass overwrite") from None
            shutil.rmtree(folder)
            plan.rows.clear()
            return
        except _BadRow as exc:
            damaged.append(f"{file.name} ({exc})")
            file.unlink()
            continue
        plan.rows[int(m.group(1))] = file
    if damaged:
        warnings.warn(f"'{folder}': removed {len(damaged)} damaged row file(s), exported again: {damaged[0]}"
                      + (" ..." if len(damaged) > 1 else ""), CacheWarning, stacklevel=3)


def _recover_parts(path: Path, config_json: str, specs: Dict[str, tuple], overwrite: bool, plan: _Plan) -> None:
    """Take the valid finished rows of ``<path>.part<k>.h5`` (left by sharded exports of earlier versions)
    into row files, then remove the part. An unreadable part (its writer was killed) is warned about and
    removed: its pairs are exported again. A readable part with other settings is an error naming it."""
    import h5py

    folder = rows_dir(path)
    for part in sorted(path.parent.glob(path.name + ".part*.h5")):
        try:
            with h5py.File(part, "r") as g:
                if g.attrs.get("config") != config_json:
                    if not overwrite:
                        raise ValueError(f"'{part}' was made with other settings (or is not a cache): remove that "
                                         f"file or pass overwrite")
                elif "done" in g:
                    names = [n for n in g if n != "done"]
                    done = g["done"][:].astype(bool)
                    bad: Dict[int, str] = {}
                    for k in np.nonzero(done & ~plan.covered())[0]:
                        row = {n: g[n][k] for n in names}
                        why = invalid_rows({n: np.asarray(a)[None] for n, a in row.items()})
                        if why or set(row) != {n for n in specs if n != "done"}:
                            bad[int(k)] = why.get(0, "datasets missing")
                            continue
                        folder.mkdir(parents=True, exist_ok=True)
                        plan.rows[int(k)] = _write_row(folder, int(k), {n: np.asarray(a) for n, a in row.items()},
                                                       config_json)
                    if bad:
                        warnings.warn(f"'{part}': invalid data in {_describe(bad)}, marked done by a killed "
                                      f"writer: exporting them again", CacheWarning, stacklevel=3)
        except OSError as exc:
            warnings.warn(f"'{part}' cannot be read ({str(exc).splitlines()[0]}; a killed writer leaves such "
                          f"files): removed, its pairs are exported again", CacheWarning, stacklevel=3)
        part.unlink()


def _plan(path: Path, config_json: str, specs: Dict[str, tuple], overwrite: bool, P: int) -> _Plan:
    """Everything an (interrupted) export left for ``path``, checked (see the module docstring)."""
    plan = _Plan(P)
    _check_cache(path, config_json, overwrite, plan)
    _scan_rows(path, config_json, specs, overwrite, plan)
    _recover_parts(path, config_json, specs, overwrite, plan)
    return plan


def _finish(path: Path, config_json: str, specs: Dict[str, tuple], plan: _Plan) -> bool:
    """Write the cache once every row is covered: the rows of the existing file and the row files go into a
    temporary file, which is fsynced and renamed onto ``path``; then ``<path>.rows`` is removed. Returns
    whether the cache is complete. A kill at any moment leaves either the old state or the finished file."""
    import shutil

    import h5py

    if not plan.covered().all():
        return False
    folder = rows_dir(path)
    rows = plan.rows  # a row file wins over the same row of the cache file
    if rows:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".merge.h5.tmp{os.getpid()}"
        try:
            if plan.have.any():
                shutil.copyfile(path, tmp)
            with h5py.File(tmp, "a") as f:
                for k in sorted(rows):
                    try:
                        row = _read_row(rows[k], config_json, specs)
                    except (_BadRow, _OtherSettings) as exc:
                        raise ValueError(f"'{rows[k]}' is damaged ({exc}): remove it and run the export "
                                         f"again") from None
                    if "done" not in f:  # a new file: the datasets, once the descriptor size is known
                        P, N = specs["keypoints0"][0][:2]
                        L, D = specs["lines0"][0][1], int(row["descriptors0"].shape[-1])
                        for name, (shape, dt) in _specs(P, N, L, D, specs["descriptors0"][1]).items():
                            f.create_dataset(name, shape=shape, dtype=dt,
                                             chunks=(1,) + shape[1:] if len(shape) > 1 else None)
                    for name, a in row.items():
                        f[name][k] = a
                    f["done"][k] = True
                if not f["done"][:].all():  # cannot happen: every row is covered
                    raise RuntimeError(f"internal error: '{tmp}' is incomplete")
                f.attrs["config"] = config_json
                f.attrs["format"] = FORMAT
            replace_durably(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
    if folder.is_dir():
        shutil.rmtree(folder)
    return True


def _export_rows(pairs, pipeline, path: Path, todo: Sequence[int], config_json: str, specs: Dict[str, tuple],
                 n_nodes: int, n_lines: int, progress: bool = True, progress_position: int = 0,
                 stop: Optional[Callable[[], bool]] = None) -> List[int]:
    """Extract, pad and label the pairs ``todo``, each stored durably as a row file of ``<path>.rows`` as soon
    as it is done. ``stop()`` (optional) is asked between pairs; True ends the loop (a worker whose parent
    died). Returns the rows stored."""
    from tqdm import tqdm

    folder = rows_dir(path)
    folder.mkdir(parents=True, exist_ok=True)
    bar = tqdm(todo, desc=f"export {path.name}", unit="pair", disable=not progress, dynamic_ncols=True,
               position=progress_position)
    stored: List[int] = []
    for k in bar:
        if stop is not None and stop():
            break
        item = pairs[k]
        wf0 = pipeline.extract(item["image0"])
        wf1 = pipeline.extract(item["image1"])
        ex = make_example(wf0, wf1, item["H_0to1"], n_nodes, n_lines)
        row = _row_arrays(ex, int(item.get("source", -1)), specs)
        bad = invalid_rows({n: a[None] for n, a in row.items()})
        if bad:
            raise ValueError(f"pair {k}: the front-end gave an invalid row ({bad[0]})")
        _write_row(folder, int(k), row, config_json)
        stored.append(int(k))
    bar.close()
    return stored


def export_cache(
    pairs,
    path: Union[str, os.PathLike],
    pipeline,
    n_nodes: Optional[int] = None,
    n_lines: Optional[int] = None,
    half_descriptors: bool = True,
    progress: bool = True,
    settings: Optional[Dict[str, Any]] = None,
    overwrite: bool = False,
    rows: Optional[Sequence[int]] = None,
    progress_position: int = 0,
) -> Path:
    """Extract, pad, label and store every pair of ``pairs`` in an HDF5 file (see the module docstring).

    Crash-safe: each finished pair is first stored on its own in ``<path>.rows/`` (atomic rename), and
    ``path`` is written (to a temporary file, renamed) only once every pair is done. After a kill, calling
    again with the same settings keeps every finished pair and does the rest.

    Args:
        pairs: a :class:`~lightgluestick.train.data.HomographyPairs` (or any dataset of dicts with
            ``image0``, ``image1`` ``[3, H, W]``, ``H_0to1`` ``[3, 3]`` and ``source``).
        path: the ``.h5`` file. An existing file made with the same settings is completed (resumed; rows
            marked done but invalid are done again); with other settings it is an error unless ``overwrite``.
        pipeline: an object with ``extract(image [C, H, W]) -> Wireframe``
            (:class:`lightgluestick.pipeline.Pipeline`).
        n_nodes, n_lines: slots per view (default ``2 * max_lines + max_keypoints`` and ``max_lines`` of
            the pipeline).
        half_descriptors: store descriptors in float16.
        progress: tqdm progress bar.
        settings: JSON-able description of how ``pairs`` and ``pipeline`` were made (stored, compared on resume).
        overwrite: remove a cache, row folder or part file made with other settings (or unreadable) instead
            of raising.
        rows: compute only these pairs (a shard; default all). ``path`` is written when this completes the
            set; until then the finished pairs wait in ``<path>.rows/``.
        progress_position: tqdm line of this bar (one per worker process).

    Returns:
        ``path`` (which exists once every pair is done).
    """
    path = Path(path)
    if n_lines is None:
        n_lines = int(getattr(pipeline, "max_lines"))
    if n_nodes is None:
        kp = getattr(getattr(pipeline, "extractor", None), "max_keypoints", None)
        if kp is None:
            raise ValueError("give n_nodes: the pipeline does not say its max_keypoints")
        n_nodes = default_n_nodes(int(kp), n_lines)
    P = len(pairs)
    if P < 1:
        raise ValueError("no pairs to export")
    wanted = range(P) if rows is None else sorted(set(int(r) for r in rows))
    if any(not 0 <= k < P for k in wanted):
        raise ValueError(f"rows must be in [0, {P})")
    config_json = _config_json(P, n_nodes, n_lines, half_descriptors, settings)
    specs = _specs(P, n_nodes, n_lines, -1, np.float16 if half_descriptors else np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    plan = _plan(path, config_json, specs, overwrite, P)
    covered = plan.covered()
    todo = [k for k in wanted if not covered[k]]
    if todo:
        stored = _export_rows(pairs, pipeline, path, todo, config_json, specs, n_nodes, n_lines, progress,
                              progress_position)
        plan.rows.update({k: _row_file(path, k) for k in stored})
    _finish(path, config_json, specs, plan)
    return path


# ------------------------------------------------------------------------------------------------- reading
# the small datasets, checked for every row when a cache is opened (the big ones when a row is read)
_QUICK_CHECK = ("H_0to1",) + tuple(f"{n}{i}" for i in (0, 1) for n in (
    "image_size", "keypoint_mask", "num_junctions", "line_mask", "lines_junc_idx", "gt_matches", "gt_line_matches"))


def _invalid_message(path: Path, bad: Dict[int, str]) -> str:
    return (f"feature cache '{path}': invalid data in {_describe(bad)} (an interrupted export?): run "
            f"'lightgluestick train export' with the same settings again, it exports such rows again")


class CachedPairs(Dataset):
    """Training examples read from an export (:func:`export_cache`).

    Items are the matcher's input keys (``keypoints{i}``, ``keypoint_scores{i}``, ``descriptors{i}`` float32,
    ``lines{i}``, ``lines_junc_idx{i}`` int64, ``line_scores{i}``, ``keypoint_mask{i}``, ``line_mask{i}``,
    ``image_size{i}``) plus ``H_0to1``, the GT labels ``gt_matches{i}``, ``gt_line_matches{i}`` (int64) and
    the positives ``gt_assignment [N, N]`` / ``gt_line_assignment [L, L]`` (bool, rebuilt from the labels),
    and ``index``. Batch them with :func:`collate`.

    Args:
        path: the ``.h5`` file.
        indices: optional subset of rows (default all).
        in_memory: read the whole file at construction (fast epochs for small caches).
    """

    def __init__(self, path: Union[str, os.PathLike], indices: Optional[Sequence[int]] = None, in_memory: bool = False):
        import h5py

        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"feature cache not found: '{self.path}' (make it with 'lightgluestick train export')")
        try:
            with h5py.File(self.path, "r") as f:
                if f.attrs.get("format") != FORMAT or "done" not in f:
                    raise ValueError(f"'{self.path}' is not a lightgluestick training cache")
                self.config = json.loads(f.attrs["config"])
                done = f["done"][:]
                self.names = [n for n in f if n not in ("done",)]
                self._mem = {n: f[n][:] for n in self.names} if in_memory else None
                if not done.all():
                    raise ValueError(f"'{self.path}' is incomplete ({int(done.sum())}/{len(done)} pairs): "
                                     f"run the export again to finish it")
                # every row, on the small datasets (all of them when in memory); items check their whole row
                keys = self.names if in_memory else [n for n in _QUICK_CHECK if n in f]
                bad: Dict[int, str] = {}
                for a in range(0, len(done), 512):
                    src = self._mem if in_memory else f
                    block = {n: src[n][a:a + 512] for n in keys}
                    bad.update({a + r: why for r, why in invalid_rows(block).items()})
                if bad:
                    raise ValueError(_invalid_message(self.path, bad))
        except OSError as exc:
            raise ValueError(f"cannot read feature cache '{self.path}': {exc}") from None
        P = len(done)
        self.indices = list(range(P)) if indices is None else [int(i) for i in indices]
        if any(not 0 <= i < P for i in self.indices):
            raise ValueError(f"indices out of range [0, {P})")
        self.n_nodes = int(self.config["n_nodes"])
        self.n_lines = int(self.config["n_lines"])
        self._file = None

    def __len__(self) -> int:
        return len(self.indices)

    def _h5(self):
        if self._file is None:  # opened lazily, once per worker process
            import h5py

            self._file = h5py.File(self.path, "r")
        return self._file

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_file"] = None
        return state

    def __getitem__(self, i: int) -> Dict[str, torch.Tensor]:
        k = self.indices[i]
        src = self._mem if self._mem is not None else self._h5()
        row = {n: np.array(src[n][k]) for n in self.names}
        bad = invalid_rows({n: a[None] for n, a in row.items()})
        if bad:
            raise ValueError(_invalid_message(self.path, {k: bad[0]}))
        ex: Dict[str, torch.Tensor] = {}
        for n in self.names:
            t = torch.from_numpy(row[n])
            if t.dtype in (torch.float16,):
                t = t.float()
            elif t.dtype in (torch.int16, torch.int32):
                t = t.long()
            ex[n] = t
        ex["gt_assignment"] = _assignment_from_labels(ex["gt_matches0"], self.n_nodes)
        ex["gt_line_assignment"] = _assignment_from_labels(ex["gt_line_matches0"], self.n_lines)
        ex["index"] = torch.tensor(k)
        return ex


class OnlineExamples:
    """Online extraction for GPU runs: turns a batch of :class:`HomographyPairs` items into a training batch
    with a (frozen) pipeline on its device. Call ``online(batch) -> batch`` in the main process."""

    def __init__(self, pipeline, n_nodes: Optional[int] = None, n_lines: Optional[int] = None):
        self.pipeline = pipeline
        self.n_lines = int(n_lines if n_lines is not None else pipeline.max_lines)
        kp = getattr(getattr(pipeline, "extractor", None), "max_keypoints", None)
        self.n_nodes = int(n_nodes if n_nodes is not None else default_n_nodes(int(kp), self.n_lines))

    def __call__(self, batch: Dict[str, Any]) -> Dict[str, Any]:
        dev = self.pipeline.device
        items = []
        for b in range(batch["image0"].shape[0]):
            wf0 = self.pipeline.extract(batch["image0"][b].to(dev))
            wf1 = self.pipeline.extract(batch["image1"][b].to(dev))
            ex = make_example(wf0, wf1, batch["H_0to1"][b].to(dev), self.n_nodes, self.n_lines)
            ex["index"] = batch["index"][b].to(dev)
            items.append(ex)
        return collate(items)


# ------------------------------------------------------------------------------------------------- CLI
def _export_settings(images: str, n_pairs: int, seed: int, cfg, augment: bool) -> Dict[str, Any]:
    from .data import DEFAULT_HOMOGRAPHY, sampler_settings

    return {"images": str(images), "seed": int(seed), "patch_shape": list(cfg.patch_shape),
            "augment": bool(augment), "homography": DEFAULT_HOMOGRAPHY, "features": cfg.features,
            "lines": cfg.lines, "max_keypoints": cfg.max_keypoints, "max_lines": cfg.max_lines,
            "merge_radius": cfg.merge_radius, "requested_pairs": n_pairs,
            **sampler_settings(cfg)}  # empty for the reference's sampler: older caches stay valid


def export_split(cfg, split: str, images: Optional[str] = None, out: Optional[str] = None,
                 n_pairs: Optional[int] = None, seed: Optional[int] = None, pipeline=None,
                 progress: bool = True, overwrite: bool = False, half_descriptors: bool = True,
                 workers: int = 1) -> Path:
    """Export the ``train`` or ``val`` cache described by a :class:`~lightgluestick.train.config.TrainConfig`
    (``{split}_images``, ``n_{split}_pairs``, ``data_seed`` (+1 for val), ``{split}_cache``), each argument
    overriding the config.

    ``workers > 1`` runs that many processes (one torch thread each unless ``num_threads`` says otherwise),
    each on a shard of the missing pairs, storing row files in ``<out>.rows/`` that this process merges
    into ``out`` at the end (after an interruption, the next call keeps them). The result equals a
    one-process export run with the workers' thread count (a different thread count can change float
    rounding in the front-end).
    """
    from .data import HomographyPairs, pairs_options

    if split not in ("train", "val"):
        raise ValueError(f"split must be 'train' or 'val', got {split!r}")
    images = images if images is not None else getattr(cfg, f"{split}_images")
    out = out if out is not None else getattr(cfg, f"{split}_cache")
    if images is None:
        raise ValueError(f"no images for the {split} split: give --images or set {split}_images in the recipe")
    if out is None:
        raise ValueError(f"no output file for the {split} split: give --out or set {split}_cache in the recipe")
    n_pairs = n_pairs if n_pairs is not None else getattr(cfg, f"n_{split}_pairs")
    seed = seed if seed is not None else cfg.data_seed + (0 if split == "train" else 1)
    pairs = HomographyPairs(images, n_pairs=n_pairs, seed=seed, **pairs_options(cfg))
    settings = _export_settings(images, len(pairs), seed, cfg, cfg.augment)
    kw = dict(n_nodes=default_n_nodes(cfg.max_keypoints, cfg.max_lines), n_lines=cfg.max_lines,
              half_descriptors=half_descriptors, settings=settings)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if workers > 1:
        return _export_sharded(cfg, split, images, Path(out), n_pairs, seed, pairs, kw, workers, progress, overwrite)
    if pipeline is None:
        dev = None if cfg.device == "auto" else cfg.device
        pipeline = make_pipeline(cfg, dev)
    return export_cache(pairs, out, pipeline, progress=progress, overwrite=overwrite, **kw)


def _export_worker(cfg_dict: Dict[str, Any], split: str, images: str, out: str, n_pairs: int, seed: int,
                   rows: List[int], kw: Dict[str, Any], threads: int, position: int, progress: bool) -> None:
    import multiprocessing as mp

    from .config import TrainConfig
    from .data import HomographyPairs, pairs_options

    torch.set_num_threads(threads)
    cfg = TrainConfig(**cfg_dict)
    pairs = HomographyPairs(images, n_pairs=n_pairs, seed=seed, **pairs_options(cfg))
    pipeline = make_pipeline(cfg, None if cfg.device == "auto" else cfg.device)
    P = len(pairs)
    config_json = _config_json(P, kw["n_nodes"], kw["n_lines"], kw["half_descriptors"], kw["settings"])
    specs = _specs(P, kw["n_nodes"], kw["n_lines"], -1, np.float16 if kw["half_descriptors"] else np.float32)
    parent = mp.parent_process()
    _export_rows(pairs, pipeline, Path(out), rows, config_json, specs, kw["n_nodes"], kw["n_lines"], progress,
                 position, stop=lambda: parent is not None and not parent.is_alive())


def _export_sharded(cfg, split, images, out: Path, n_pairs, seed, pairs, kw, workers, progress, overwrite) -> Path:
    """:func:`export_split` with ``workers`` processes, each storing row files of a shard of the missing pairs
    in ``<out>.rows/``; this process then writes ``out`` (:func:`_finish`). A worker stops when this process
    dies (checked between pairs)."""
    import multiprocessing as mp

    P = len(pairs)
    config_json = _config_json(P, kw["n_nodes"], kw["n_lines"], kw["half_descriptors"], kw["settings"])
    specs = _specs(P, kw["n_nodes"], kw["n_lines"], -1, np.float16 if kw["half_descriptors"] else np.float32)
    out.parent.mkdir(parents=True, exist_ok=True)
    plan = _plan(out, config_json, specs, overwrite, P)
    todo = [int(k) for k in np.nonzero(~plan.covered())[0]]
    failed: List[Optional[int]] = []
    if todo:
        threads = max(1, (cfg.num_threads or workers) // workers)
        ctx = mp.get_context("spawn")  # no forked torch/OpenMP state
        procs = []
        for k in range(min(workers, len(todo))):
            args = (cfg.to_dict(), split, str(images), str(out), n_pairs, seed, todo[k::workers], kw, threads, k,
                    progress)
            procs.append(ctx.Process(target=_export_worker, args=args))
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        failed = [p.exitcode for p in procs if p.exitcode != 0]
        plan.rows.clear()
        _scan_rows(out, config_json, specs, overwrite, plan)  # the rows the workers stored
    complete = _finish(out, config_json, specs, plan)
    if failed or not complete:
        raise RuntimeError(f"{len(failed)} export worker(s) failed (exit codes {failed}); "
                           f"run the export again to finish '{out}' (finished pairs are kept)")
    return out


def main_export(argv: Optional[Sequence[str]] = None) -> int:
    """``lightgluestick train export [--recipe cpu] [--split train|val|both] [--images SRC] [--out FILE.h5]
    [--n-pairs N] [--seed S] [--overwrite] [key=value ...]``: returns 0, or 2 with a one-line message."""
    import argparse
    import sys
    import time

    from .config import load_config

    prog = "lightgluestick train export"

    class _P(argparse.ArgumentParser):
        def error(self, message):
            raise ValueError(message)

    p = _P(prog=prog, description="Extract and label a fixed, seeded set of homography pairs into an HDF5 cache.")
    p.add_argument("--recipe", default="cpu", help="recipe giving the data and front-end settings (default: cpu)")
    p.add_argument("--split", default="both", choices=["train", "val", "both"])
    p.add_argument("--images", default=None, help="folder or .txt list of images (default: the recipe's)")
    p.add_argument("--out", default=None, help="output .h5 (default: the recipe's train_cache / val_cache)")
    p.add_argument("--n-pairs", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--overwrite", action="store_true",
                   help="replace a cache (or its row folder or part files) made with other settings, or unreadable")
    p.add_argument("--fp32-descriptors", action="store_true", help="store descriptors in float32 (default float16)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--workers", type=int, default=1,
                   help="processes sharing the pairs (one torch thread each by default); 2 on a 2-core CPU")
    p.add_argument("overrides", nargs="*", help="config overrides key=value (e.g. max_keypoints=256)")

    def _show(message, category, filename, lineno, file=None, line=None):  # one line per CacheWarning
        if issubclass(category, CacheWarning):
            print(f"{prog}: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    shown = warnings.showwarning
    try:
        args = p.parse_args(list(argv) if argv is not None else None)
        cfg = load_config(args.recipe, args.overrides)
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        splits = ["train", "val"] if args.split == "both" else [args.split]
        if len(splits) > 1 and (args.images or args.out):
            raise ValueError("--images / --out need a single --split (train or val)")
        if args.n_pairs is not None and args.n_pairs < 1:
            raise ValueError(f"--n-pairs must be positive, got {args.n_pairs}")
        pipeline = None
        warnings.showwarning = _show
        for split in splits:
            if split == "val" and not (args.images or cfg.val_images):
                continue
            t0 = time.perf_counter()
            if pipeline is None and args.workers == 1:
            
                pipeline = make_pipeline(cfg, None if cfg.device == "auto" else cfg.device)
            path = export_split(cfg, split, args.images, args.out, args.n_pairs, args.seed, pipeline,
                                progress=not args.no_progress, overwrite=args.overwrite,
                                half_descriptors=not args.fp32_descriptors, workers=args.workers)
            with __import__("h5py").File(path, "r") as f:
                n = int(f["done"][:].sum())
            dt = time.perf_counter() - t0
            print(f"{split}: {n} pairs in '{path}' ({dt:.1f} s)")
    except (ValueError, TypeError, FileNotFoundError, KeyError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2
    finally:
        warnings.showwarning = shown
    return 0


# ------------------------------------------------------------------------------------------ front-end
def make_pipeline(cfg: Any, device: Optional[str] = None):
    """The frozen front-end (a :class:`~lightgluestick.frontend.Frontend`: no matcher is built) with
    the config's feature / line settings."""
    from ..frontend import Frontend

    return Frontend(features=cfg.features, lines=cfg.lines, max_keypoints=cfg.max_keypoints,
                    max_lines=cfg.max_lines, merge_radius=cfg.merge_radius, device=device)
