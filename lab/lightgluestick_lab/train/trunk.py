"""Cached trunk states (layer 6): train the line path of the last ``k`` layers from stored node states.

With LightGlue's attention and point heads frozen and the ALMP layers before layer ``s = n_layers - k``
left at their zero initialisation (exactly the identity, which inference skips), the node states entering
layer ``s`` are a fixed function of a cached pair and of its keypoint budget. ``lightgluestick train
export-trunk`` computes them once per pair of a training cache, for every ``k`` of ``trunk_splits``, and
stores them with the budgeted pair; ``lightgluestick train fit`` with ``line_path_layers: k`` then runs only
layers ``s ..`` from them (:meth:`~lightgluestick_lab.train.model.TrainableLightGlueStick.forward` with ``states``), training
the ALMP layers and the line heads of those layers (:func:`line_path_parameters`).

Every pair keeps one keypoint budget, drawn in ``max_keypoints_range`` from ``(seed, pair index)``
(:func:`~lightgluestick_lab.train.budget.batch_budget` with the pair index for the step), so a batch mixes
budgets; padded node slots are masked and do not change the states of the real ones.

Layout of ``trunk_cache`` (a folder): ``config.json`` (what the states are a function of: the training
cache's settings, a fingerprint of the trunk's weights, the budget rule, the splits, the dtype) and
``part_NNNNN.h5`` files of up to :data:`PART_SIZE` consecutive pairs, each written to a temporary name,
flushed and renamed. A killed export keeps every finished part; a rerun with the same settings does the rest,
also with another pair count (``trunk_pairs``: a part's states do not depend on it).

Datasets of a part (leading axis: the part's pairs; ``N`` node slots, ``L`` line slots, ``D`` state size):
``index`` ``[P]``, ``H_0to1`` ``[P, 3, 3]``, and per image ``i``: ``keypoints{i}`` ``[P, N, 2]``,
``keypoint_mask{i}`` ``[P, N]``, ``num_junctions{i}`` ``[P]``, ``image_size{i}`` ``[P, 2]``,
``lines_junc_idx{i}`` ``[P, L, 2]``, ``line_mask{i}`` ``[P, L]``, ``gt_matches{i}`` ``[P, N]``,
``gt_line_matches{i}`` ``[P, L]``, and ``states{s}_{i}`` ``[P, N, D]`` for every start layer ``s``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from .budget import apply_keypoint_budget, batch_budget
from .examples import assignment_from_labels, collate

__all__ = ["PART_SIZE", "TRUNK_FORMAT", "pair_example", "line_path_parameters", "trunk_fingerprint", "check_trunk_identity",
           "export_trunk", "TrunkPairs", "add_arguments", "run"]

#: pairs per part file (one rename per part: what a kill can lose)
PART_SIZE = 32
TRUNK_FORMAT = "lightgluestick-trunk-states-v1"
_PER_IMAGE = ("keypoints", "keypoint_mask", "num_junctions", "image_size", "lines_junc_idx", "line_mask",
              "gt_matches", "gt_line_matches")


def line_path_parameters(model: torch.nn.Module, k: int) -> list[str]:
    """Names of the parameters of the line path of the last ``k`` layers: their ALMP layers
    (``transformers.j.line_layer``) and their line heads (``log_assignment.j.final_proj_line``, the line
    matchability ``log_assignment.j.endp_matchability``), ``j >= n_layers - k``."""
    n_layers = int(model.conf.n_layers)
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= n_layers:
        raise ValueError(f"line_path_layers must be an int in [1, {n_layers}], got {k!r}")
    s = n_layers - k
    pat = re.compile(r"^(transformers\.(\d+)\.line_layer\.|log_assignment\.(\d+)\.(final_proj_line|endp_matchability)\.)")
    out = []
    for name, _ in model.named_parameters():
        m = pat.match(name)
        if m and int(m.group(2) or m.group(3)) >= s:
            out.append(name)
    return out


def trunk_fingerprint(model: torch.nn.Module, start_layer: int) -> str:
    """A hash of every parameter and buffer the states entering layer ``start_layer`` depend on
    (``input_proj``, ``posenc``, ``transformers.0 .. start_layer - 1``), in float32."""
    h = hashlib.sha256()
    keep = ("input_proj.", "posenc.") + tuple(f"transformers.{j}." for j in range(start_layer))
    for name, t in sorted(model.state_dict().items()):
        if name.startswith(keep):
            h.update(name.encode())
            h.update(t.detach().to(torch.float32).cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def check_trunk_identity(model: torch.nn.Module, start_layer: int) -> None:
    """Raise ``ValueError`` unless the ALMP layers before ``start_layer`` are exactly the identity (their update
    MLP's last linear layer all zero): only then are cached states those of the model run in full."""
    for j in range(start_layer):
        lin = model.transformers[j].line_layer.ffn[-1]
        if bool(lin.weight.detach().any()) or (lin.bias is not None and bool(lin.bias.detach().any())):
            raise ValueError(f"the ALMP layer of layer {j} is not the identity: states cached before layer "
                             f"{start_layer} would not be this model's (train from cached states needs the first "
                             f"{start_layer} ALMP layers at their zero initialisation)")


def pair_example(base, p: int, budget_range: Sequence[int] | None, seed: int) -> dict[str, Any]:
    """Pair ``p`` of the training cache as a batch of one, at its keypoint budget."""
    batch = collate([base[p]])
    if budget_range:
        batch = apply_keypoint_budget(batch, batch_budget(int(seed), int(p), int(budget_range[0]), int(budget_range[1])))
    return batch


def _config(base, n_pairs: int, fingerprints: dict[int, str], splits: Sequence[int], budget_range, seed: int,
            dtype: str) -> dict[str, Any]:
    return {"format": TRUNK_FORMAT, "base_cache": base.config, "n_pairs": int(n_pairs),
            "splits": sorted(int(s) for s in splits), "fingerprints": {str(s): f for s, f in sorted(fingerprints.items())},
            "max_keypoints_range": list(budget_range) if budget_range else None, "seed": int(seed),
            "dtype": dtype, "part_size": PART_SIZE}


def _pad(a: np.ndarray, n: int, axis: int = 1) -> np.ndarray:
    if a.shape[axis] >= n:
        return a
    width = [(0, 0)] * a.ndim
    width[axis] = (0, n - a.shape[axis])
    return np.pad(a, width)


def _expected(n_pairs: int, part: int) -> int:
    """Pairs of part ``part`` when ``n_pairs`` pairs have states."""
    return max(0, min(PART_SIZE, n_pairs - part * PART_SIZE))


def _part_size(folder: Path, part: int) -> int:
    """Pairs in a finished part file (-1 when it is missing or unreadable)."""
    import h5py

    f = folder / f"part_{part:05d}.h5"
    if not f.is_file():
        return -1
    try:
        with h5py.File(f, "r") as h:
            return int(h["index"].shape[0])
    except (OSError, KeyError):
        return -1


def _write_part(folder: Path, part: int, rows: list[dict[str, np.ndarray]]) -> None:
    import h5py

    from lightgluestick.durable import replace_durably, storage_error, temp_name

    final = folder / f"part_{part:05d}.h5"
    tmp = temp_name(final)
    try:
        with h5py.File(tmp, "w") as f:
            for key in rows[0]:
                data = np.stack([r[key] for r in rows], 0)
                opts = {"compression": "lzf", "chunks": (1,) + data.shape[1:]} if data.ndim >= 3 else {}
                f.create_dataset(key, data=data, **opts)
            f.attrs["format"] = TRUNK_FORMAT
        replace_durably(tmp, final)
    except OSError as exc:
        raise (storage_error(exc, final) or exc) from None
    finally:
        if tmp.exists():
            tmp.unlink()


def export_trunk(base, model: torch.nn.Module, out: str | os.PathLike, splits: Sequence[int],
                 budget_range: Sequence[int] | None = None, seed: int = 0, dtype: str = "float32",
                 overwrite: bool = False, progress: bool = True, n_pairs: int | None = None) -> Path:
    """Store the node states entering layer ``n_layers - k`` of every pair of ``base``, for each ``k`` of
    ``splits`` (module docstring for the layout and the resume rule).

    Args:
        base: the training cache (:class:`~lightgluestick_lab.train.dataset.CachedPairs`).
        model: the initialisation, a :class:`~lightgluestick_lab.train.model.TrainableLightGlueStick` (its first
            ALMP layers the identity, :func:`check_trunk_identity`); run in eval mode without gradients, on its
            device.
        out: the folder.
        splits: the ``k`` (layers trained from the states), each in ``[1, n_layers]``.
        budget_range: ``[lo, hi]`` keypoints per view, one budget per pair; None keeps every cached keypoint.
        seed: the budget seed.
        dtype: ``"float32"`` or ``"float16"`` states.
        overwrite: replace a folder made with other settings instead of raising.
        n_pairs: the first this many pairs of ``base`` (default all).

    Returns:
        ``out``.
    """
    from tqdm import tqdm

    n_layers = int(model.conf.n_layers)
    ks = sorted({int(k) for k in splits})
    if not ks or any(not 1 <= k <= n_layers for k in ks):
        raise ValueError(f"splits must be layer counts in [1, {n_layers}], got {list(splits)!r}")
    if dtype not in ("float32", "float16"):
        raise ValueError(f"dtype must be 'float32' or 'float16', got {dtype!r}")
    starts = sorted({n_layers - k for k in ks})
    P = len(base) if n_pairs is None else int(n_pairs)
    if isinstance(n_pairs, bool) or not 1 <= P <= len(base):
        raise ValueError(f"n_pairs must be in [1, {len(base)}] (the pairs of the training cache), got {n_pairs!r}")
    check_trunk_identity(model, max(starts))
    config = _config(base, P, {s: trunk_fingerprint(model, s) for s in starts}, ks, budget_range, seed, dtype)
    from lightgluestick.durable import OutputLock

    out = Path(out)
    with OutputLock(out):  # one writer: a second export into the same folder is refused, naming the holder
        cfg_file = out / "config.json"
        if out.exists():
            if not out.is_dir():
                raise ValueError(f"trunk cache '{out}' exists and is not a folder")
            old = None
            if cfg_file.is_file():
                try:
                    old = json.loads(cfg_file.read_text())
                except ValueError:
                    old = None
            # the pair count is not part of the match: a part holds the same states whatever the count
            same = old is not None and {k: v for k, v in old.items() if k != "n_pairs"} == \
                {k: v for k, v in config.items() if k != "n_pairs"}
            if not same:
                if not overwrite and (old is not None or any(out.iterdir())):
                    raise ValueError(f"trunk cache '{out}' was made with other settings (or is unreadable): "
                                     f"pass --overwrite to replace it")
                for f in out.glob("*part_*.h5*"):
                    f.unlink()
        out.mkdir(parents=True, exist_ok=True)
        from lightgluestick.durable import write_atomically

        write_atomically(cfg_file, json.dumps(config, sort_keys=True))

        parts = range((P + PART_SIZE - 1) // PART_SIZE)
        todo = [q for q in parts if _part_size(out, q) != _expected(P, q)]
        np_dtype = np.float32 if dtype == "float32" else np.float16
        N, L = int(base.n_nodes), int(base.n_lines)
        was_training = model.training
        model.eval()
        dev = next(model.parameters()).device
        bar = tqdm(total=P, initial=P - sum(min(PART_SIZE, P - q * PART_SIZE) for q in todo), desc=f"trunk {out.name}",
                   unit="pair", disable=not progress, dynamic_ncols=True)
        try:
            for q in todo:
                rows = []
                for p in range(q * PART_SIZE, min(P, (q + 1) * PART_SIZE)):
                    batch = pair_example(base, p, budget_range, seed)
                    data = {k: (v.to(dev) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
                    if "view0" in batch:
                        data["view0"] = {"image_size": batch["image_size0"].to(dev)}
                        data["view1"] = {"image_size": batch["image_size1"].to(dev)}
                    row: dict[str, np.ndarray] = {"index": np.asarray(p, np.int64),
                                                  "H_0to1": batch["H_0to1"][0].numpy().astype(np.float64)}
                    for i in (0, 1):
                        for key in _PER_IMAGE:
                            a = batch[f"{key}{i}"][0].numpy()
                            if key in ("keypoints", "keypoint_mask", "gt_matches"):
                                a = _pad(a, N, 0)
                            elif key in ("lines_junc_idx", "line_mask", "gt_line_matches"):
                                a = _pad(a, L, 0)
                            row[f"{key}{i}"] = a
                    with torch.no_grad():
                        states = model.trunk_states(data, starts)  # one pass for every split
                        for s in starts:
                            st = states[s]
                            for i in (0, 1):
                                row[f"states{s}_{i}"] = _pad(st[i][0].float().cpu().numpy().astype(np_dtype), N, 0)
                    rows.append(row)
                    bar.update(1)
                _write_part(out, q, rows)
        finally:
            bar.close()
            model.train(was_training)
    return out


class TrunkPairs(Dataset):
    """Training examples with the trunk states entering layer ``start_layer`` (``trunk_states0/1``), read from
    an :func:`export_trunk` folder. Items hold the matcher's keys (``descriptors{i}`` are zeros of
    ``input_dim`` columns: the layers after the trunk never read them), the GT labels and positives, and
    ``index``; batch them with :func:`~lightgluestick_lab.train.examples.collate` (which cuts the padding).

    Args:
        path: the folder.
        start_layer: the layer the states enter (``n_layers - k``); must be one of the export's.
        input_dim: descriptor size of the features.
        fingerprint: when given, the export's fingerprint of the trunk for ``start_layer`` must equal it
            (:func:`trunk_fingerprint` of the model being trained).
    """

    def __init__(self, path: str | os.PathLike, start_layer: int, input_dim: int = 128,
                 fingerprint: str | None = None):
        import h5py

        self.path = Path(path)
        cfg_file = self.path / "config.json"
        if not cfg_file.is_file():
            raise ValueError(f"trunk cache not found: '{self.path}' (make it with 'lightgluestick train export-trunk')")
        try:
            self.config = json.loads(cfg_file.read_text())
        except ValueError:
            raise ValueError(f"trunk cache '{self.path}': config.json is not valid JSON") from None
        if self.config.get("format") != TRUNK_FORMAT:
            raise ValueError(f"'{self.path}' is not a trunk cache")
        fps = self.config.get("fingerprints", {})
        if str(start_layer) not in fps:
            have = sorted(int(s) for s in fps)
            raise ValueError(f"trunk cache '{self.path}' holds states entering layers {have}, not {start_layer}: "
                             f"export it with that split")
        if fingerprint is not None and fps[str(start_layer)] != fingerprint:
            raise ValueError(f"trunk cache '{self.path}' was computed with other trunk weights than this model's "
                             f"(fingerprint {fps[str(start_layer)]} != {fingerprint}): export it again from this init")
        P, size = int(self.config["n_pairs"]), int(self.config["part_size"])
        if size != PART_SIZE:
            raise ValueError(f"trunk cache '{self.path}' has parts of {size} pairs, this version writes {PART_SIZE}")
        missing = [q for q in range((P + size - 1) // size) if _part_size(self.path, q) != _expected(P, q)]
        if missing:
            raise ValueError(f"trunk cache '{self.path}' is incomplete ({len(missing)} part(s) missing): run "
                             f"'lightgluestick train export-trunk' again to finish it")
        self.start_layer = int(start_layer)
        self.input_dim = int(input_dim)
        self.part_size = size
        self.n_pairs = P
        with h5py.File(self.path / "part_00000.h5", "r") as f:
            self.n_nodes = int(f["keypoints0"].shape[1])
            self.n_lines = int(f["line_mask0"].shape[1])
        self._files: dict[int, Any] = {}

    def __len__(self) -> int:
        return self.n_pairs

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_files"] = {}
        return state

    def _part(self, q: int):
        if q not in self._files:
            import h5py

            self._files[q] = h5py.File(self.path / f"part_{q:05d}.h5", "r")
        return self._files[q]

    def __getitem__(self, idx: int) -> dict[str, torch.Tensor]:
        if not 0 <= int(idx) < self.n_pairs:
            raise IndexError(idx)
        q, r = divmod(int(idx), self.part_size)
        f = self._part(q)
        ex: dict[str, torch.Tensor] = {"index": torch.tensor(int(f["index"][r])),
                                       "H_0to1": torch.from_numpy(np.asarray(f["H_0to1"][r]))}
        for i in (0, 1):
            for key in _PER_IMAGE:
                t = torch.from_numpy(np.asarray(f[f"{key}{i}"][r]))
                if t.dtype in (torch.int16, torch.int32):
                    t = t.long()
                elif t.dtype == torch.float16:
                    t = t.float()
                ex[f"{key}{i}"] = t
            ex[f"trunk_states{i}"] = torch.from_numpy(np.asarray(f[f"states{self.start_layer}_{i}"][r])).float()
            ex[f"descriptors{i}"] = torch.zeros(self.n_nodes, self.input_dim)
        ex["gt_assignment"] = assignment_from_labels(ex["gt_matches0"], self.n_nodes)
        ex["gt_line_assignment"] = assignment_from_labels(ex["gt_line_matches0"], self.n_lines)
        return ex


# ------------------------------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick train export-trunk [--recipe R] [--overwrite] [key=value ...]``: the training
    cache (``train_cache``), the folder (``trunk_cache``), the splits (``trunk_splits``), the budget rule
    (``max_keypoints_range``, ``seed``) and the initialisation (``init``) come from the recipe."""
    from .config import DEFAULT_RECIPE, config_help

    p.epilog = config_help()
    p.add_argument("--recipe", default=DEFAULT_RECIPE, help="recipe (name or YAML file)")
    p.add_argument("--overwrite", action="store_true", help="replace a trunk cache made with other settings")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", help="config overrides key=value")


def run(args: argparse.Namespace) -> int:
    """``lightgluestick train export-trunk``: one summary line on stdout; bad input raises ValueError."""
    import time

    from .checkpoint import build_model
    from .config import load_config
    from .dataset import CachedPairs

    cfg = load_config(args.recipe, args.overrides)
    if not cfg.trunk_cache:
        raise ValueError("the recipe sets no trunk_cache (the folder of trunk states)")
    if not cfg.train_cache:
        raise ValueError("the recipe sets no train_cache (the training cache the states are computed from)")
    base = CachedPairs(cfg.train_cache)
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    model = build_model(cfg)
    t0 = time.perf_counter()
    out = export_trunk(base, model, cfg.trunk_cache, cfg.trunk_splits, cfg.max_keypoints_range, cfg.seed,
                       cfg.trunk_dtype, overwrite=args.overwrite, progress=not args.no_progress, n_pairs=cfg.trunk_pairs)
    print(f"trunk states of {cfg.trunk_pairs or len(base)} pairs for k = {sorted(cfg.trunk_splits)} in '{out}' "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0
