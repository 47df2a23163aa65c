"""Row storage of the training cache (layer 6): the file layout, row files, checks and recovery.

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

Writing: :mod:`.export`; reading: :class:`~lightgluestick_lab.train.dataset.CachedPairs`, which checks the rows
it reads and names the file and the row of invalid data.
"""


from __future__ import annotations

import json
import os
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lightgluestick.durable import replace_durably, storage_error, temp_name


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


def invalid_rows(block: dict[str, np.ndarray]) -> dict[int, str]:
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
    bad: dict[int, str] = {}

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


def describe_rows(bad: dict[int, str], limit: int = 8) -> str:
    """``rows 3, 7 (image_size0 is not finite and positive)``: the rows and the reason of the first."""
    rows = list(bad)
    shown = ", ".join(str(r) for r in rows[:limit]) + (f", ... ({len(rows)} rows)" if len(rows) > limit else "")
    return f"row{'s' if len(rows) > 1 else ''} {shown} ({bad[rows[0]]})"


# ------------------------------------------------------------------------------------------------- layout
def row_specs(P: int, N: int, L: int, D: int, desc_dtype) -> dict[str, tuple]:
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


def settings_json(n_pairs: int, n_nodes: int, n_lines: int, half_descriptors: bool,
                 settings: dict[str, Any] | None) -> str:
    """The JSON stored in ``attrs["config"]``: what a resumed export must match."""
    config = {"n_pairs": int(n_pairs), "n_nodes": int(n_nodes), "n_lines": int(n_lines),
              "half_descriptors": bool(half_descriptors), **(settings or {})}
    return json.dumps(config, sort_keys=True)


FORMAT = "lightgluestick-train-cache-v1"
_ROW_RE = re.compile(r"row_(\d+)\.npz")


def rows_dir(path: str | os.PathLike) -> Path:
    """The folder ``<path>.rows`` where an export keeps its finished rows until the cache is complete."""
    path = Path(path)
    return path.with_name(path.name + ".rows")


def _row_name(k: int) -> str:
    return f"row_{k:07d}.npz"


def row_file(path: Path, k: int) -> Path:
    """The row file of pair ``k`` of the cache ``path``."""
    return rows_dir(path) / _row_name(k)


def row_arrays(ex: dict[str, torch.Tensor], source: int, specs: dict[str, tuple]) -> dict[str, np.ndarray]:
    """One row (the shapes of ``specs`` without the row axis) in the stored dtypes."""
    row = {name: ex[name].detach().cpu().numpy().astype(dt) for name, (_, dt) in specs.items()
           if name not in ("source", "done")}
    row["source"] = np.asarray(source, dtype=np.int32)
    return row


def write_row(folder: Path, k: int, row: dict[str, np.ndarray], config_json: str) -> Path:
    """Store row ``k`` durably as ``row_<k>.npz``: written to a temporary name, fsynced, then renamed, so
    the file either does not exist or holds the whole row (a kill at any moment cannot leave half a row).
    A full disk is a :class:`~lightgluestick.durable.StorageError` naming the file."""
    final = folder / _row_name(k)
    tmp = temp_name(final)
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, __config__=np.array(config_json), **row)
        replace_durably(tmp, final)
    except OSError as exc:
        raise (storage_error(exc, final) or exc) from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return final


class _BadRow(Exception):
    pass


class _OtherSettings(Exception):
    pass


def _read_row(file: Path, config_json: str, specs: dict[str, tuple]) -> dict[str, np.ndarray]:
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


class ExportPlan:
    """What an export finds on disk: ``have [P]`` the valid rows of the cache file, ``rows`` the finished row
    files ``{row: file}``."""

    def __init__(self, P: int):
        self.have = np.zeros(P, dtype=bool)
        self.rows: dict[int, Path] = {}

    def covered(self) -> np.ndarray:
        c = self.have.copy()
        c[list(self.rows)] = True
        return c


def _check_cache(path: Path, config_json: str, overwrite: bool, plan: ExportPlan) -> None:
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
                    bad: dict[int, str] = {}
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
                        warnings.warn(f"'{path}': invalid data in {describe_rows(bad)}, marked done by an "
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


def scan_rows(path: Path, config_json: str, specs: dict[str, tuple], overwrite: bool, plan: ExportPlan) -> None:
    """Fill ``plan.rows`` with the finished row files of ``<path>.rows``. Temporary files of a killed writer
    are removed; a damaged row file is warned about, removed and exported again; rows made with other
    settings are an error naming the folder (removed when ``overwrite``)."""
    import shutil

    folder = rows_dir(path)
    if not folder.is_dir():
        return
    damaged: list[str] = []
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


def _recover_parts(path: Path, config_json: str, specs: dict[str, tuple], overwrite: bool, plan: ExportPlan) -> None:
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
                    bad: dict[int, str] = {}
                    for k in np.nonzero(done & ~plan.covered())[0]:
                        row = {n: g[n][k] for n in names}
                        why = invalid_rows({n: np.asarray(a)[None] for n, a in row.items()})
                        if why or set(row) != {n for n in specs if n != "done"}:
                            bad[int(k)] = why.get(0, "datasets missing")
                            continue
                        folder.mkdir(parents=True, exist_ok=True)
                        plan.rows[int(k)] = write_row(folder, int(k), {n: np.asarray(a) for n, a in row.items()},
                                                       config_json)
                    if bad:
                        warnings.warn(f"'{part}': invalid data in {describe_rows(bad)}, marked done by a killed "
                                      f"writer: exporting them again", CacheWarning, stacklevel=3)
        except OSError as exc:
            warnings.warn(f"'{part}' cannot be read ({str(exc).splitlines()[0]}; a killed writer leaves such "
                          f"files): removed, its pairs are exported again", CacheWarning, stacklevel=3)
        part.unlink()


def plan_export(path: Path, config_json: str, specs: dict[str, tuple], overwrite: bool, P: int) -> ExportPlan:
    """Everything an (interrupted) export left for ``path``, checked (see the module docstring)."""
    plan = ExportPlan(P)
    _check_cache(path, config_json, overwrite, plan)
    scan_rows(path, config_json, specs, overwrite, plan)
    _recover_parts(path, config_json, specs, overwrite, plan)
    return plan


def finish_cache(path: Path, config_json: str, specs: dict[str, tuple], plan: ExportPlan) -> bool:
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
                        for name, (shape, dt) in row_specs(P, N, L, D, specs["descriptors0"][1]).items():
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
        except OSError as exc:
            raise (storage_error(exc, path) or exc) from None
        finally:
            if tmp.exists():
                tmp.unlink()
    if folder.is_dir():
        shutil.rmtree(folder)
    return True



__all__ = ["CacheWarning", "invalid_rows", "describe_rows", "row_specs", "settings_json", "FORMAT", "rows_dir",
           "row_file", "row_arrays", "write_row", "ExportPlan", "scan_rows", "plan_export", "finish_cache"]
