"""Reading the training cache (layer 6): :class:`CachedPairs`; online extraction for GPU runs:
:class:`OnlineExamples`; the frozen front-end both use: :func:`make_pipeline`."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from .examples import assignment_from_labels, collate, default_n_nodes, make_example
from .rows import FORMAT, describe_rows, invalid_rows

# the small datasets, checked for every row when a cache is opened (the big ones when a row is read)
_QUICK_CHECK = ("H_0to1",) + tuple(f"{n}{i}" for i in (0, 1) for n in (
    "image_size", "keypoint_mask", "num_junctions", "line_mask", "lines_junc_idx", "gt_matches", "gt_line_matches"))


def _invalid_message(path: Path, bad: dict[int, str]) -> str:
    return (f"feature cache '{path}': invalid data in {describe_rows(bad)} (an interrupted export?): run "
            f"'lightgluestick train export' with the same settings again, it exports such rows again")


class CachedPairs(Dataset):
    """Training examples read from an export (:func:`~lightgluestick_lab.train.export.export_cache`).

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

    def __init__(self, path: str | os.PathLike, indices: Sequence[int] | None = None, in_memory: bool = False):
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
                bad: dict[int, str] = {}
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

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        k = self.indices[i]
        src = self._mem if self._mem is not None else self._h5()
        row = {n: np.array(src[n][k]) for n in self.names}
        bad = invalid_rows({n: a[None] for n, a in row.items()})
        if bad:
            raise ValueError(_invalid_message(self.path, {k: bad[0]}))
        ex: dict[str, torch.Tensor] = {}
        for n in self.names:
            t = torch.from_numpy(row[n])
            if t.dtype in (torch.float16,):
                t = t.float()
            elif t.dtype in (torch.int16, torch.int32):
                t = t.long()
            ex[n] = t
        ex["gt_assignment"] = assignment_from_labels(ex["gt_matches0"], self.n_nodes)
        ex["gt_line_assignment"] = assignment_from_labels(ex["gt_line_matches0"], self.n_lines)
        ex["index"] = torch.tensor(k)
        return ex


class OnlineExamples:
    """Online extraction for GPU runs: turns a batch of :class:`HomographyPairs` items into a training batch
    with a (frozen) pipeline on its device. Call ``online(batch) -> batch`` in the main process."""

    def __init__(self, pipeline, n_nodes: int | None = None, n_lines: int | None = None):
        self.pipeline = pipeline
        self.n_lines = int(n_lines if n_lines is not None else pipeline.max_lines)
        kp = getattr(getattr(pipeline, "extractor", None), "max_keypoints", None)
        self.n_nodes = int(n_nodes if n_nodes is not None else default_n_nodes(int(kp), self.n_lines))

    def __call__(self, batch: dict[str, Any]) -> dict[str, Any]:
        dev = self.pipeline.device
        items = []
        for b in range(batch["image0"].shape[0]):
            wf0 = self.pipeline.extract(batch["image0"][b].to(dev))
            wf1 = self.pipeline.extract(batch["image1"][b].to(dev))
            ex = make_example(wf0, wf1, batch["H_0to1"][b].to(dev), self.n_nodes, self.n_lines)
            ex["index"] = batch["index"][b].to(dev)
            items.append(ex)
        return collate(items)




# ------------------------------------------------------------------------------------------ front-end
def make_pipeline(cfg: Any, device: str | None = None):
    """The frozen front-end (a :class:`~lightgluestick.frontend.Frontend`: no matcher is built) with
    the config's feature / line settings."""
    from lightgluestick.frontend import Frontend

    return Frontend(features=cfg.features, lines=cfg.lines, max_keypoints=cfg.max_keypoints,
                    max_lines=cfg.max_lines, merge_radius=cfg.merge_radius, device=device)


__all__ = ["CachedPairs", "OnlineExamples", "make_pipeline"]
