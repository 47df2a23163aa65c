"""``lightgluestick extract``: the wireframe of every image of a folder into one HDF5 file (hloc's layout).

>>> from lightgluestick.collection import extract_features
>>> report = extract_features("images/", "features.h5", max_keypoints=1024, resize=1024)
>>> report.failed                                       # {name: reason} of the images that could not be read

Layout of ``features.h5``: one group per image, named by its path relative to the images folder (``'/'``
separators, nested groups; hloc's naming). Coordinates are ``(x, y)`` pixels of the **original** image, the
centre of the top-left pixel = (0, 0) (hloc's convention too; COLMAP's adds 0.5). ``N`` nodes = ``J``
junctions first, then the kept keypoints; ``L`` lines; ``D`` descriptor channels.

==========================  ==========  ========  ==========================================================
dataset / attribute         shape       dtype     meaning
==========================  ==========  ========  ==========================================================
``keypoints``               [N, 2]      float32   every node (hloc key), original pixels, junctions first
``descriptors``             [D, N]      float32   hloc's D x N layout
``scores``                  [N]         float32   node scores (hloc key)
``image_size``              [2]         int32     (W, H) of the original image (hloc key)
``lines``                   [L, 2, 2]   float32   detected segments, original pixels, ``lines[l, e]`` = (x, y)
``line_scores``             [L]         float32   the normalised line scores the matcher reads
``lines_junc_idx``          [L, 2]      int32     node index of each endpoint (``< num_junctions``)
``matcher_keypoints``       [N, 2]      float32   the nodes as the matcher sees them: pixels of the processed
                                                  (resized) image, the official frame's offsets kept
``matcher_image_size``      [2]         int32     (W, H) of the processed image (the matcher's normalisation;
                                                  also a dataset so that hloc's loader, which reads datasets
                                                  only, passes it to :mod:`lightgluestick.integrations.hloc`)
attr ``num_junctions``      scalar      int       ``J``
attr ``matcher_image_size`` [2]         int32     the same (W, H), as read by ``match-pairs``
attr ``scale``              [2]         float64   processed px per original px (x, y)
==========================  ==========  ========  ==========================================================

An image that cannot be read (or is too small, or over the size limits) gets an empty group with the
attribute ``error`` (the reason; hloc's readers, which list groups holding datasets, do not see it); a rerun
tries it again. File attributes: ``format`` (``lightgluestick-features-v1``), ``config`` (JSON: the front-end
configuration, ``descriptor_dim``, ``official``), ``lightgluestick_version``.

Resumable and crash-safe (:mod:`lightgluestick.collection.store`): images already in the file are skipped;
finished images are stored every ``flush_every`` images, so a killed run loses at most those in flight.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ..frontend import Frontend, FrontendConfig
from .names import IMAGE_EXTENSIONS, describe_names, list_images, read_image_list
from .store import Entry, H5Store, first_line

PathLike = Union[str, os.PathLike]

FEATURES_FORMAT = "lightgluestick-features-v1"


@dataclass
class ExtractReport:
    """What :func:`extract_features` did: ``extracted`` and ``skipped`` (already in the file) names,
    ``failed`` ``{name: reason}``, ``path`` of the output, ``seconds``."""

    path: Path
    extracted: List[str] = field(default_factory=list)
    skipped: List[str] = field(default_factory=list)
    failed: Dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0


class _ImageStages:
    """The part of a :class:`Frontend` that decodes and resizes (:meth:`Frontend.load`,
    :meth:`Frontend.prepare`, which read only ``config``): small enough to send to DataLoader workers,
    and the same code as the front-end's own."""

    def __init__(self, config: FrontendConfig) -> None:
        self.config = config

    load = Frontend.load
    prepare = Frontend.prepare


class _ImageFiles(Dataset):
    """Item ``i``: ``{"name", "image" [C, h, w] processed, "scale" (sx, sy), "size" (W, H) original}``, or
    ``{"name", "error"}`` when the file cannot be used (decoded in the DataLoader's workers)."""

    def __init__(self, root: Path, names: Sequence[str], config: FrontendConfig) -> None:
        self.root = root
        self.names = list(names)
        self.stages = _ImageStages(config)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> Dict[str, Any]:
        name = self.names[i]
        path = str(self.root / name)
        try:
            full, size = self.stages.load(path)
            small, scale = self.stages.prepare(full, path)
        except Exception as exc:  # one bad file must not end the run: reported at the end
            msg = first_line(exc)
            return {"name": name, "error": msg if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: {msg}"}
        return {"name": name, "image": small.contiguous(), "scale": tuple(scale), "size": tuple(size)}


def _as_item(x: Any) -> Any:  # DataLoader(batch_size=None): items as they are
    return x


def _file_digest(path: Optional[PathLike]) -> Optional[str]:
    if path is None:
        return None
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def features_config(frontend: Frontend) -> Dict[str, Any]:
    """Everything that determines the content of ``features.h5`` (the device does not)."""
    cfg = dataclasses.asdict(frontend.config)
    cfg.pop("device", None)
    sp = cfg.pop("superpoint_weights", None)
    cfg["superpoint_weights_sha256"] = _file_digest(sp) if sp is not None else None
    cfg["official"] = bool(frontend.official)
    return {"frontend": cfg, "descriptor_dim": int(frontend.descriptor_dim)}


def wireframe_entry(frontend: Frontend, wf, original_size: Tuple[int, int]) -> Entry:
    """The ``features.h5`` group of one wireframe (layout in the module docstring)."""
    nodes, segs = frontend.to_original(wf)

    def f32(t: torch.Tensor) -> np.ndarray:
        return np.ascontiguousarray(t.detach().float().cpu().numpy())

    return Entry(
        datasets={
            "keypoints": f32(nodes),
            "descriptors": f32(wf.node_descriptors.T),
            "scores": f32(wf.node_scores),
            "image_size": np.asarray(original_size, np.int32),
            "lines": f32(segs.reshape(-1, 2, 2)),
            "line_scores": f32(wf.line_scores),
            "lines_junc_idx": wf.lines_junc_idx.detach().cpu().numpy().astype(np.int32),
            "matcher_keypoints": f32(wf.nodes),
            "matcher_image_size": np.asarray(wf.image_size, np.int32),
        },
        attrs={
            "num_junctions": int(wf.num_junctions),
            "matcher_image_size": np.asarray(wf.image_size, np.int32),
            "scale": np.asarray(tuple(getattr(wf, "scale", (1.0, 1.0))), np.float64),
        },
    )


def _names(root: Path, image_list: Optional[PathLike]) -> List[str]:
    if image_list is None:
        names = list_images(root)
        if not names:
            raise ValueError(f"no image files in '{root}' or its subfolders (names ending in "
                             f"{', '.join(IMAGE_EXTENSIONS)}, any case)")
        return names
    names = read_image_list(image_list)
    missing = [n for n in names if not (root / n).is_file()]
    if missing:
        raise ValueError(f"image list '{image_list}' names {len(missing)} file(s) not in '{root}': "
                         f"{describe_names(missing)}")
    return names


def extract_features(
    images: PathLike,
    out: PathLike,
    image_list: Optional[PathLike] = None,
    frontend: Optional[Union[Frontend, FrontendConfig]] = None,
    *,
    num_workers: int = 2,
    flush_every: int = 8,
    overwrite: bool = False,
    progress: bool = True,
    **frontend_options: Any,
) -> ExtractReport:
    """Extract the wireframe of every image of ``images`` into ``out`` (layout in the module docstring).

    Args:
        images: the images folder; names are paths relative to it.
        out: the HDF5 file to write (created, or completed when it exists with the same configuration).
        image_list: optional file naming the images to use (default: every image file under ``images``);
            names not found in ``images`` are refused before any work, listed.
        frontend: a :class:`Frontend` or :class:`FrontendConfig`; None: built from ``frontend_options``
            (:class:`FrontendConfig`'s fields).
        num_workers: DataLoader worker processes that decode and resize the images (0: in this process);
            the extraction itself runs in this process, on the front-end's device.
        flush_every: images per durable write (a kill loses at most these).
        overwrite: replace an output written with another configuration (else ``ValueError``).
        progress: show a tqdm bar.

    Returns:
        an :class:`ExtractReport`; unreadable images are in ``report.failed`` (and recorded in the file).
    """
    from tqdm import tqdm

    from .. import __version__

    t0 = time.perf_counter()
    for name, v, lo in (("num_workers", num_workers, 0), ("flush_every", flush_every, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    root = Path(images)
    if not root.is_dir():
        raise ValueError(f"images folder not found: '{root}'" if not root.exists() else f"'{root}' is not a folder")
    out = Path(out)
    names = _names(root, image_list)
    try:
        inside = out.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        inside = None
    if inside is not None and inside in set(names):
        raise ValueError(f"output '{out}' is the input image '{inside}': refusing to overwrite an input")
    if frontend is None:
        frontend = Frontend(**frontend_options)
    elif frontend_options:
        raise TypeError("pass either a frontend or front-end options, not both")
    elif isinstance(frontend, FrontendConfig):
        frontend = Frontend(frontend)
    elif not isinstance(frontend, Frontend):
        raise TypeError(f"frontend must be a Frontend or FrontendConfig, got {type(frontend).__name__}")

    store = H5Store(out, FEATURES_FORMAT, features_config(frontend), marker="keypoints",
                    attrs={"lightgluestick_version": __version__}, overwrite=overwrite)
    report = ExtractReport(path=out)
    todo = []
    for n in names:
        if n in store.entries and store.entries[n] is None:
            report.skipped.append(n)
        else:
            todo.append(n)
    if todo:
        loader = DataLoader(_ImageFiles(root, todo, frontend.config), batch_size=None, shuffle=False,
                            num_workers=num_workers, collate_fn=_as_item)
        pending: Dict[str, Entry] = {}
        with tqdm(total=len(todo), desc=f"extract {out.name}", unit="img", disable=not progress,
                  dynamic_ncols=True) as bar:
            for item in loader:
                name = item["name"]
                error = item.get("error")
                if error is None:
                    try:
                        wf = frontend.extract_prepared(item["image"])
                        wf.scale = item["scale"]
                        pending[name] = wireframe_entry(frontend, wf, item["size"])
                    except ValueError as exc:  # e.g. an image the front-end cannot use
                        error = first_line(exc)
                if error is not None:
                    pending[name] = Entry(attrs={"error": error})
                    report.failed[name] = error
                else:
                    report.extracted.append(name)
                if len(pending) >= flush_every:
                    store.write(pending)
                    pending = {}
                bar.update(1)
        store.write(pending)
    store.finish()
    report.seconds = time.perf_counter() - t0
    return report


def failure_summary(failed: Dict[str, str], limit: int = 3) -> str:
    """One line naming the failed images (the first few with their reasons, and the count of the rest)."""
    items = list(failed.items())
    shown = "; ".join(f"'{n}' ({why})" for n, why in items[:limit])
    more = f"; and {len(items) - limit} more" if len(items) > limit else ""
    return f"{len(items)} image(s) could not be used and were skipped: {shown}{more}"


__all__ = ["extract_features", "ExtractReport", "FEATURES_FORMAT", "features_config", "wireframe_entry",
           "failure_summary"]
