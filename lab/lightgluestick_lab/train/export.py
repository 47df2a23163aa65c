"""Export of the training cache (layer 6): ``lightgluestick train export``.

The front-end is frozen during training and costs more than the matcher on a CPU, so the wireframe
of both views of a fixed, seeded set of pairs is computed once (``Pipeline.extract``) and stored in
an HDF5 file with the ground truth. Every view is padded to fixed sizes so that batches stack:
``n_nodes`` node slots (junctions first, then keypoints; default ``2 * max_lines + max_keypoints``, the
reference's 500 + 512, §1.3) and ``n_lines`` line slots, with masks ``keypoint_mask*`` / ``line_mask*``
(True = real). The reference fills its slots with random points instead; here padded slots are
masked out of the matcher and labelled IGNORE (-2) by the GT (§2.1, §2.2 with masks; sections of docs/reference.md).

The file layout and what a rerun after a kill keeps: :mod:`.rows`. Sharded exports (``--workers``) write
row files from every worker; this process merges them.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .dataset import make_pipeline
from .examples import default_n_nodes, make_example
from .rows import (
    CacheWarning,
    finish_cache,
    invalid_rows,
    plan_export,
    row_arrays,
    row_file,
    row_specs,
    rows_dir,
    scan_rows,
    settings_json,
    write_row,
)


def _export_rows(pairs, pipeline, path: Path, todo: Sequence[int], config_json: str, specs: dict[str, tuple],
                 n_nodes: int, n_lines: int, progress: bool = True, progress_position: int = 0,
                 stop: Callable[[], bool] | None = None) -> list[int]:
    """Extract, pad and label the pairs ``todo``, each stored durably as a row file of ``<path>.rows`` as soon
    as it is done. ``stop()`` (optional) is asked between pairs; True ends the loop (a worker whose parent
    died). Returns the rows stored."""
    from tqdm import tqdm

    folder = rows_dir(path)
    folder.mkdir(parents=True, exist_ok=True)
    bar = tqdm(todo, desc=f"export {path.name}", unit="pair", disable=not progress, dynamic_ncols=True,
               position=progress_position)
    stored: list[int] = []
    for k in bar:
        if stop is not None and stop():
            break
        item = pairs[k]
        wf0 = pipeline.extract(item["image0"])
        wf1 = pipeline.extract(item["image1"])
        ex = make_example(wf0, wf1, item["H_0to1"], n_nodes, n_lines)
        row = row_arrays(ex, int(item.get("source", -1)), specs)
        bad = invalid_rows({n: a[None] for n, a in row.items()})
        if bad:
            raise ValueError(f"pair {k}: the front-end gave an invalid row ({bad[0]})")
        write_row(folder, int(k), row, config_json)
        stored.append(int(k))
    bar.close()
    return stored


def export_cache(
    pairs,
    path: str | os.PathLike,
    pipeline,
    n_nodes: int | None = None,
    n_lines: int | None = None,
    half_descriptors: bool = True,
    progress: bool = True,
    settings: dict[str, Any] | None = None,
    overwrite: bool = False,
    rows: Sequence[int] | None = None,
    progress_position: int = 0,
) -> Path:
    """Extract, pad, label and store every pair of ``pairs`` in an HDF5 file (see the module docstring).

    Crash-safe: each finished pair is first stored on its own in ``<path>.rows/`` (atomic rename), and
    ``path`` is written (to a temporary file, renamed) only once every pair is done. After a kill, calling
    again with the same settings keeps every finished pair and does the rest.

    Args:
        pairs: a :class:`~lightgluestick_lab.train.data.HomographyPairs` (or any dataset of dicts with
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
        n_lines = int(pipeline.max_lines)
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
    config_json = settings_json(P, n_nodes, n_lines, half_descriptors, settings)
    specs = row_specs(P, n_nodes, n_lines, -1, np.float16 if half_descriptors else np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    plan = plan_export(path, config_json, specs, overwrite, P)
    covered = plan.covered()
    todo = [k for k in wanted if not covered[k]]
    if todo:
        stored = _export_rows(pairs, pipeline, path, todo, config_json, specs, n_nodes, n_lines, progress,
                              progress_position)
        plan.rows.update({k: row_file(path, k) for k in stored})
    finish_cache(path, config_json, specs, plan)
    return path



def _export_settings(images: str, n_pairs: int, seed: int, cfg, augment: bool) -> dict[str, Any]:
    from .data import DEFAULT_HOMOGRAPHY, sampler_settings

    return {"images": str(images), "seed": int(seed), "patch_shape": list(cfg.patch_shape),
            "augment": bool(augment), "homography": DEFAULT_HOMOGRAPHY, "features": cfg.features,
            "lines": cfg.lines, "max_keypoints": cfg.max_keypoints, "max_lines": cfg.max_lines,
            "merge_radius": cfg.merge_radius, "requested_pairs": n_pairs,
            **sampler_settings(cfg)}  # empty for the reference's sampler: older caches stay valid


def export_split(cfg, split: str, images: str | None = None, out: str | None = None,
                 n_pairs: int | None = None, seed: int | None = None, pipeline=None,
                 progress: bool = True, overwrite: bool = False, half_descriptors: bool = True,
                 workers: int = 1) -> Path:
    """Export the ``train`` or ``val`` cache described by a :class:`~lightgluestick_lab.train.config.TrainConfig`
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


def _export_worker(cfg_dict: dict[str, Any], split: str, images: str, out: str, n_pairs: int, seed: int,
                   rows: list[int], kw: dict[str, Any], threads: int, position: int, progress: bool) -> None:
    import multiprocessing as mp

    from .config import TrainConfig
    from .data import HomographyPairs, pairs_options

    torch.set_num_threads(threads)
    cfg = TrainConfig(**cfg_dict)
    pairs = HomographyPairs(images, n_pairs=n_pairs, seed=seed, **pairs_options(cfg))
    pipeline = make_pipeline(cfg, None if cfg.device == "auto" else cfg.device)
    P = len(pairs)
    config_json = settings_json(P, kw["n_nodes"], kw["n_lines"], kw["half_descriptors"], kw["settings"])
    specs = row_specs(P, kw["n_nodes"], kw["n_lines"], -1, np.float16 if kw["half_descriptors"] else np.float32)
    parent = mp.parent_process()
    _export_rows(pairs, pipeline, Path(out), rows, config_json, specs, kw["n_nodes"], kw["n_lines"], progress,
                 position, stop=lambda: parent is not None and not parent.is_alive())


def _export_sharded(cfg, split, images, out: Path, n_pairs, seed, pairs, kw, workers, progress, overwrite) -> Path:
    """:func:`export_split` with ``workers`` processes, each storing row files of a shard of the missing pairs
    in ``<out>.rows/``; this process then writes ``out`` (:func:`finish_cache`). A worker stops when this process
    dies (checked between pairs)."""
    import multiprocessing as mp

    P = len(pairs)
    config_json = settings_json(P, kw["n_nodes"], kw["n_lines"], kw["half_descriptors"], kw["settings"])
    specs = row_specs(P, kw["n_nodes"], kw["n_lines"], -1, np.float16 if kw["half_descriptors"] else np.float32)
    out.parent.mkdir(parents=True, exist_ok=True)
    plan = plan_export(out, config_json, specs, overwrite, P)
    todo = [int(k) for k in np.nonzero(~plan.covered())[0]]
    failed: list[int | None] = []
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
        scan_rows(out, config_json, specs, overwrite, plan)  # the rows the workers stored
    complete = finish_cache(out, config_json, specs, plan)
    if failed or not complete:
        raise RuntimeError(f"{len(failed)} export worker(s) failed (exit codes {failed}); "
                           f"run the export again to finish '{out}' (finished pairs are kept)")
    return out


# ------------------------------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick train export [--recipe cpu] [--split train|val|both] [--images SRC]
    [--out FILE.h5] [--n-pairs N] [--seed S] [--overwrite] [key=value ...]``; the data and front-end
    settings come from the recipe (:class:`~lightgluestick_lab.train.config.TrainConfig`)."""
    from .config import DEFAULT_RECIPE, config_help

    p.epilog = config_help()
    p.add_argument("--recipe", default=DEFAULT_RECIPE,
                   help="recipe giving the data and front-end settings (name or YAML file)")
    p.add_argument("--split", default="both", choices=["train", "val", "both"], help="which cache to export")
    p.add_argument("--images", default=None, help="folder or .txt list of images (None: the recipe's)")
    p.add_argument("--out", default=None, help="output .h5 (None: the recipe's train_cache / val_cache)")
    p.add_argument("--n-pairs", type=int, default=None,
                   help="pairs to export (None: the recipe's n_train_pairs / n_val_pairs)")
    p.add_argument("--seed", type=int, default=None, help="pair seed (None: the recipe's data_seed, +1 for val)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a cache (or its row folder or part files) made with other settings, or unreadable")
    p.add_argument("--fp32-descriptors", action="store_true", help="store descriptors in float32 (default float16)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--workers", type=int, default=1,
                   help="processes sharing the pairs (one torch thread each by default); 2 on a 2-core CPU")
    p.add_argument("overrides", nargs="*", help="config overrides key=value (e.g. max_keypoints=256)")


def run(args: argparse.Namespace) -> int:
    """``lightgluestick train export``: one line per split on stdout, each :class:`CacheWarning` on one line
    of stderr; bad input raises ValueError."""
    import time

    import h5py

    from .config import load_config

    def _show(message, category, filename, lineno, file=None, line=None):  # one line per CacheWarning
        if issubclass(category, CacheWarning):
            print(f"lightgluestick train export: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    shown = warnings.showwarning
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
    try:
        for split in splits:
            if split == "val" and not (args.images or cfg.val_images):
                continue
            t0 = time.perf_counter()
            if pipeline is None and args.workers == 1:
                pipeline = make_pipeline(cfg, None if cfg.device == "auto" else cfg.device)
            path = export_split(cfg, split, args.images, args.out, args.n_pairs, args.seed, pipeline,
                                progress=not args.no_progress, overwrite=args.overwrite,
                                half_descriptors=not args.fp32_descriptors, workers=args.workers)
            with h5py.File(path, "r") as f:
                n = int(f["done"][:].sum())
            print(f"{split}: {n} pairs in '{path}' ({time.perf_counter() - t0:.1f} s)")
    finally:
        warnings.showwarning = shown
    return 0


__all__ = ["export_cache", "export_split", "add_arguments", "run"]
