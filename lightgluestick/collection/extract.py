"""``lightgluestick extract``: the wireframe of every image of a folder into one HDF5 file (hloc's layout).

>>> from lightgluestick.collection import extract_features
>>> report = extract_features("images/", "features.h5", max_keypoints=1024, resize=1024)
>>> report.failed                                       # {name: reason} of the images that could not be read

The layout of ``features.h5`` (one group per image, hloc's keys plus ``lines``, ``matcher_*``, attributes)
is documented in docs/collections.md. Coordinates are ``(x, y)`` pixels of the **original** image, centre
of the top-left pixel = (0, 0); ``N`` nodes = ``J`` junctions first, then keypoints.

With ``rotations``, each image's quarter turn is decided once, against the collection's first image, by
the rule of :meth:`lightgluestick.Pipeline.match`; features stay in the given image's pixels. Unreadable
images get an empty group with an ``error`` attribute and are tried again on a rerun. Resumable and
crash-safe (:mod:`lightgluestick.collection.store`): unchanged images (:func:`image_fingerprint`) are
skipped, finished ones stored every ``flush_every`` images; one writer per output (lock ``<out>.lock``).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ..durable import same_file
from ..frontend import Frontend, FrontendConfig
from .distributed import DEFAULT_TIMEOUT_S, RankGroup, RankInfo, rank_device, rank_from_env, shard, threads_per_rank, wants_cuda
from .names import image_names
from .store import Entry, H5Store, first_line

PathLike = str | os.PathLike

FEATURES_FORMAT = "lightgluestick-features-v1"


@dataclass
class ExtractReport:
    """What :func:`extract_features` did: ``extracted`` and ``skipped`` (already in the file) names,
    ``failed`` ``{name: reason}``, ``ignored`` ``{name: why}`` (entries of the folder with an image ending
    that are no image file: folders, symbolic links that loop or lead nowhere), ``changed`` (in the file before,
    extracted again because the image file changed; among ``extracted``), ``path`` of the output,
    ``seconds``, ``rank`` / ``world_size`` (0 / 1 unless sharded)."""

    path: Path
    extracted: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    ignored: dict[str, str] = field(default_factory=dict)
    changed: list[str] = field(default_factory=list)
    seconds: float = 0.0
    rank: int = 0
    world_size: int = 1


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

    def __getitem__(self, i: int) -> dict[str, Any]:
        name = self.names[i]
        path = str(self.root / name)
        try:
            fingerprint = image_fingerprint(path)
            full, size = self.stages.load(path)
            small, scale = self.stages.prepare(full, path)
        except Exception as exc:  # one bad file must not end the run: reported at the end
            msg = first_line(exc)
            return {"name": name, "error": msg if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: {msg}"}
        return {"name": name, "image": small.contiguous(), "scale": tuple(scale), "size": tuple(size),
                "fingerprint": fingerprint}


def image_fingerprint(path: PathLike) -> str:
    """``"<size>:<mtime ns>:<16 hex digits>"``: the size, the modification time and a SHA-256 of the content
    of an image file (stored with its features, see :func:`image_unchanged`)."""
    st = os.stat(path)
    return f"{st.st_size}:{st.st_mtime_ns}:{_file_digest(path)}"


def image_unchanged(path: PathLike, stored: Any) -> bool:
    """Whether the image file at ``path`` is the one whose :func:`image_fingerprint` is ``stored``: the same
    size and modification time, or else the same content hash (a copy that kept the bytes). False when
    ``stored`` is absent or not a fingerprint, or the file cannot be read."""
    if isinstance(stored, bytes):
        stored = stored.decode(errors="replace")
    if not isinstance(stored, str) or stored.count(":") != 2:
        return False
    size, mtime, digest = stored.split(":")
    try:
        st = os.stat(path)
        if f"{st.st_size}:{st.st_mtime_ns}" == f"{size}:{mtime}":
            return True
        return str(st.st_size) == size and _file_digest(path) == digest
    except OSError:
        return False


class _Turner:
    """The rotation search of ``extract``: each image's turn against the reference image (turn 0), with
    the search of :meth:`lightgluestick.Pipeline.match` and the default matcher of the features."""

    def __init__(self, frontend: Frontend, root: Path, reference: str, rotations: tuple[int, ...]) -> None:
        from ..pipeline import Pipeline

        self.pipe = Pipeline(frontend)
        self.reference, self.rotations = reference, rotations
        self.stages = _ImageStages(frontend.config)
        self.root = root
        self._ref = None

    def reference_wireframe(self):
        if self._ref is None:
            path = str(self.root / self.reference)
            full, size = self.stages.load(path)
            small, scale = self.stages.prepare(full, path)
            self._ref = self.pipe.frontend.extract_processed(small, scale, size)
        return self._ref

    def __call__(self, name: str, image: torch.Tensor, scale, size) -> tuple[Any, int]:
        """``(wireframe, turn)`` of one processed image ``[C, h, w]`` (``scale``, original ``size (W, H)``)."""
        from ..rotation import choose

        if name == self.reference or len(self.rotations) == 1:
            angle = 0 if name == self.reference else self.rotations[0]
            return self.pipe.extract_turned(image, tuple(scale), tuple(size), None, angle, {}), angle
        wfs = {a: self.pipe.extract_turned(image, tuple(scale), tuple(size), None, a, {}) for a in self.rotations}
        rows = self.pipe.rank_turns(self.reference_wireframe(), wfs, {})
        angle = choose((r["rotation"], r["score"]) for r in rows)
        return wfs[angle], angle


def _as_item(x: Any) -> Any:  # DataLoader(batch_size=None): items as they are
    return x


def _file_digest(path: PathLike | None) -> str | None:
    if path is None:
        return None
    from ..weights import file_sha256

    return file_sha256(path)[:16]


def features_config(frontend: Frontend) -> dict[str, Any]:
    """Everything that determines the content of ``features.h5`` (the device does not)."""
    cfg = dataclasses.asdict(frontend.config)
    cfg.pop("device", None)
    sp = cfg.pop("superpoint_weights", None)
    cfg["superpoint_weights_sha256"] = _file_digest(sp) if sp is not None else None
    cfg["official"] = bool(frontend.official)
    return {"frontend": cfg, "descriptor_dim": int(frontend.descriptor_dim)}


def wireframe_entry(frontend: Frontend, wf, original_size: tuple[int, int], rotation: int | None = None) -> Entry:
    """The ``features.h5`` group of one wireframe (layout in the module docstring). ``rotation``: the turn
    ``wf`` was extracted at (its image turned counter-clockwise by that many degrees): ``keypoints`` and
    ``lines`` are mapped back to the image as given (``original_size``), the ``rotation`` attribute recorded."""
    nodes, segs = frontend.to_original(wf)
    if rotation:
        from ..rotation import unturn_points

        nodes, segs = unturn_points(nodes, rotation, original_size), unturn_points(segs, rotation, original_size)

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
            **({} if rotation is None else {"rotation": int(rotation)}),
        },
    )


def extract_features(
    images: PathLike,
    out: PathLike,
    image_list: PathLike | None = None,
    frontend: Frontend | FrontendConfig | None = None,
    *,
    num_workers: int = 2,
    flush_every: int = 8,
    overwrite: bool = False,
    progress: bool = True,
    threads: int | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    rank: RankInfo | None = None,
    rotations: Any = None,
    **frontend_options: Any,
) -> ExtractReport:
    """Extract the wireframe of every image of ``images`` into ``out`` (layout in the module docstring).

    Args:
        images: the images folder; names are paths relative to it.
        out: the HDF5 file to write (created, or completed when it exists with the same configuration).
        image_list: optional file naming the images to use (default: every image file under ``images``);
            names not in ``images`` are refused, listed, before any work.
        frontend: a :class:`Frontend` or :class:`FrontendConfig`; None: built from ``frontend_options``
            (:class:`FrontendConfig`'s fields; ``device`` None = ``cuda:LOCAL_RANK`` in a sharded run).
        num_workers: DataLoader processes that decode and resize (0: this process, which extracts).
        flush_every: images per durable write (a kill loses at most these).
        overwrite: replace an output written with another configuration (else ``ValueError``).
        progress: show a tqdm bar (rank 0's share in a sharded run).
        threads: ``torch.set_num_threads`` for the run (restored after); None: unchanged in a single
            process, the available cores divided by the number of ranks in a sharded run.
        timeout_s: sharded runs: seconds a rank waits for the others before it gives up.
        rank: this process's place in a sharded run; None: from torchrun's environment variables.
        rotations: None, or quarter turns in degrees (``(0, 90, 180, 270)`` or ``"all"``), decided per image
            (module docstring, "Rotation search"), recorded as ``rotation``; a bad list is a ValueError first.

    Sharded (``torchrun --nproc_per_node=K``, :mod:`lightgluestick.collection.distributed`): the groups of
    ``flush_every`` images left are dealt to the ranks in turn and rank 0 merges the parts in the images'
    order, so the output does not depend on ``K`` (as :func:`match_pairs`).

    Returns the :class:`ExtractReport` (unreadable images in ``report.failed``, also recorded in the file);
    rank 0's covers every rank, the others' their own images.
    """
    if rotations is not None:
        from ..rotation import check_rotations, ordered

        rotations = ordered(check_rotations(rotations))
    info = rank_from_env() if rank is None else rank
    for name, v, lo in (("num_workers", num_workers, 0), ("flush_every", flush_every, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    n_threads = threads_per_rank(info.world_size, threads) if (info.distributed or threads is not None) else None
    if info.distributed and frontend is None:
        frontend_options["device"] = rank_device(frontend_options.get("device"), info)
    elif info.distributed and isinstance(frontend, FrontendConfig):
        frontend = dataclasses.replace(frontend, device=rank_device(frontend.device, info))
    wanted = frontend.device if isinstance(frontend, Frontend) else (
        frontend.device if isinstance(frontend, FrontendConfig) else frontend_options.get("device"))
    cuda = wants_cuda(wanted)
    before = torch.get_num_threads()
    if n_threads is not None:
        torch.set_num_threads(n_threads)
    try:
        with RankGroup(info, cuda=cuda, timeout_s=timeout_s) as group:
            return _extract(group, images, Path(out), image_list, frontend, num_workers, flush_every, overwrite,
                            progress, frontend_options, rotations)
    finally:
        torch.set_num_threads(before)


def _prepare(images, out: Path, image_list, frontend, frontend_options
             ) -> tuple[Path, list[str], dict[str, str], Frontend]:
    root = Path(images)
    if not root.is_dir():
        raise ValueError(f"images folder not found: '{root}'" if not root.exists() else f"'{root}' is not a folder")
    names, ignored = image_names(root, image_list)
    if image_list is not None and same_file(out, image_list):
        raise ValueError(f"output '{out}' is the image list '{image_list}': refusing to overwrite an input")
    try:
        inside = out.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        inside = None
    if inside is not None and inside in set(names):
        raise ValueError(f"output '{out}' is the input image '{inside}': refusing to overwrite an input")
    if out.exists():  # a hard link to an input, or a symbolic link into the folder
        for n in names:
            if same_file(out, root / n):
                raise ValueError(f"output '{out}' is the input image '{n}': refusing to overwrite an input")
    if frontend is None:
        frontend = Frontend(**frontend_options)
    elif frontend_options:
        raise TypeError("pass either a frontend or front-end options, not both")
    elif isinstance(frontend, FrontendConfig):
        frontend = Frontend(frontend)
    elif not isinstance(frontend, Frontend):
        raise TypeError(f"frontend must be a Frontend or FrontendConfig, got {type(frontend).__name__}")
    return root, names, ignored, frontend


def _extract(group: RankGroup, images, out: Path, image_list, frontend, num_workers: int, flush_every: int,
             overwrite: bool, progress: bool, frontend_options: dict[str, Any], rotations=None) -> ExtractReport:
    from .. import __version__

    t0 = time.perf_counter()
    info = group.info
    err: BaseException | None = None
    try:
        root, names, ignored, frontend = _prepare(images, out, image_list, frontend, frontend_options)
    except Exception as exc:  # noqa: BLE001 - every rank learns of it in check()
        err = exc
    group.check(err, "checking the inputs")
    config = features_config(frontend)
    turner = None
    if rotations is not None and err is None:
        from ..rotation import DEFAULT_RULE, SEARCH_KEYPOINTS

        config.update(rotations=list(rotations), rotation_reference=names[0] if names else None,
                      rotation_rule=DEFAULT_RULE, rotation_search_keypoints=SEARCH_KEYPOINTS)
        turner = _Turner(frontend, root, names[0], rotations) if names else None
    store_args = dict(fmt=FEATURES_FORMAT, config=config, marker="keypoints",
                      attrs={"lightgluestick_version": __version__})
    plan, err, store = None, None, None
    if info.rank == 0:  # rank 0 alone reads what is done (and removes a killed run's temporary files)
        try:
            store = H5Store(out, overwrite=overwrite, entry_attrs=("image_fingerprint",), **store_args)
            stored = [n for n in names if n in store.entries and store.entries[n] is None]
            changed = [n for n in stored
                       if not image_unchanged(root / n, store.info.get(n, {}).get("image_fingerprint"))]
            skip = set(stored) - set(changed)
            done = [n for n in stored if n in skip]
            plan = ([n for n in names if n not in skip], done, changed, store.next_index)
        except Exception as exc:  # noqa: BLE001
            err = exc
    try:
        group.check(err, "reading the output")
        todo, done, changed, base = group.broadcast(plan)
        if info.rank != 0:
            store = H5Store(out, scan=False, **store_args)
        report = _extract_todo(group, store, root, out, frontend, todo, done, ignored, base, num_workers,
                               flush_every, progress, t0, turner)
        if info.rank == 0:
            extracted = set(report.extracted)
            report.changed = [n for n in changed if n in extracted]
        return report
    finally:
        if store is not None:
            store.close()


def _extract_todo(group: RankGroup, store: H5Store, root: Path, out: Path, frontend: Frontend, todo: list[str],
                  done: list[str], ignored: dict[str, str], base: int, num_workers: int, flush_every: int,
                  progress: bool, t0: float, turner: _Turner | None = None) -> ExtractReport:
    from tqdm import tqdm

    info = group.info
    report = ExtractReport(path=out, skipped=list(done), ignored=dict(ignored), rank=info.rank,
                           world_size=info.world_size)

    mine = shard(todo, flush_every, info)
    err = None
    try:
        if mine:
            order = [n for _, chunk in mine for n in chunk]
            num_workers = workers_that_fit(num_workers, frontend.config)
            loader = DataLoader(_ImageFiles(root, order, frontend.config), batch_size=None, shuffle=False,
                                num_workers=num_workers, collate_fn=_as_item,
                                timeout=WORKER_TIMEOUT_S if num_workers else 0)
            chunks = iter(mine)
            b, chunk = next(chunks)
            pending: dict[str, Entry] = {}
            seen = 0
            desc = f"extract {out.name}" + (f" ({info})" if info.distributed else "")
            with tqdm(total=len(order), desc=desc, unit="img", disable=not progress or info.rank != 0,
                      dynamic_ncols=True) as bar:
                for item in _items(loader, num_workers):
                    name = item["name"]
                    error = item.get("error")
                    if error is None:
                        try:
                            if turner is None:
                                wf = frontend.extract_prepared(item["image"])
                                wf.scale = item["scale"]
                                pending[name] = wireframe_entry(frontend, wf, item["size"])
                            else:
                                wf, angle = turner(name, item["image"], item["scale"], item["size"])
                                pending[name] = wireframe_entry(frontend, wf, item["size"], angle)
                            pending[name].attrs["image_fingerprint"] = item["fingerprint"]
                        except ValueError as exc:  # e.g. an image the front-end cannot use
                            error = first_line(exc)
                    if error is not None:
                        pending[name] = Entry(attrs={"error": error})
                        report.failed[name] = error
                    else:
                        report.extracted.append(name)
                    seen += 1
                    if seen == len(chunk):  # one part per dealt group: the same parts for any K
                        store.write(pending, index=base + b)
                        pending, seen = {}, 0
                        b, chunk = next(chunks, (None, None))
                    bar.update(1)
    except Exception as exc:  # noqa: BLE001
        err = exc
    if info.distributed:  # also the barrier before the merge
        group.check(err, "extracting (the finished images are kept: run again to resume)")
        results = group.gather((report.extracted, report.failed), "collecting the ranks' results")
        if info.rank == 0:
            position = {n: i for i, n in enumerate(todo)}
            report.extracted = sorted((n for e, _ in results for n in e), key=position.__getitem__)
            failed = {n: why for _, f in results for n, why in f.items()}
            report.failed = {n: failed[n] for n in sorted(failed, key=position.__getitem__)}
    elif err is not None:
        raise err
    if info.rank == 0:
        store.finish()
    report.seconds = time.perf_counter() - t0
    return report


#: where DataLoader workers put the images they hand over (Linux)
SHM_DIR = "/dev/shm"
#: seconds the extraction waits for one image from a DataLoader worker before it gives up
WORKER_TIMEOUT_S = 600.0
#: images each DataLoader worker holds ready (PyTorch's prefetch_factor)
_PREFETCH = 2


def workers_that_fit(num_workers: int, config: FrontendConfig, warn: Callable[[str], None] | None = None) -> int:
    """``num_workers``, or 0 when the shared memory the workers hand images over in (:data:`SHM_DIR`) has
    less free space than the images they hold ready (``num_workers`` x 2 x the largest processed image,
    3 channels of float32): a worker that runs out of it dies and the run would wait for it forever.
    The fallback is said in one warning line."""
    if num_workers == 0 or not os.path.isdir(SHM_DIR):
        return num_workers
    try:
        free = shutil.disk_usage(SHM_DIR).free
    except OSError:
        return num_workers
    side = config.resize or 4096
    pixels = side * side if config.max_pixels is None else min(side * side, config.max_pixels)
    need = num_workers * _PREFETCH * pixels * 3 * 4
    if free >= need:
        return num_workers
    (warn or _warn_line)(f"{SHM_DIR} has {free / 2**20:.0f} MiB free, the {num_workers} decoding worker(s) need about "
                    f"{need / 2**20:.0f} MiB: decoding in this process instead (--num-workers 0); give the "
                    f"container more shared memory (docker run --shm-size) to decode in parallel")
    return 0


def _warn_line(message: str) -> None:
    print(f"lightgluestick: warning: {message}", file=sys.stderr)


def _items(loader: DataLoader, num_workers: int):
    """The loader's items; a worker that died or stopped answering is a ValueError naming --num-workers 0."""
    it = iter(loader)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except RuntimeError as exc:
            if num_workers == 0:
                raise
            raise ValueError(f"a decoding worker failed ({first_line(exc)}): run again with --num-workers 0 "
                             f"(num_workers=0), or give the workers more shared memory ({SHM_DIR})") from None
        yield item


def failure_summary(failed: dict[str, str], limit: int = 3) -> str:
    """One line naming the failed images (the first few with their reasons, and the count of the rest)."""
    items = list(failed.items())
    shown = "; ".join(f"{n!r} ({why})" for n, why in items[:limit])
    more = f"; and {len(items) - limit} more" if len(items) > limit else ""
    return f"{len(items)} image(s) could not be used and were skipped: {shown}{more}"


def ignored_summary(ignored: dict[str, str], limit: int = 3) -> str:
    """One line naming the entries of the images folder with an image ending that are no image file."""
    items = list(ignored.items())
    shown = "; ".join(f"{n!r} ({why})" for n, why in items[:limit])
    more = f"; and {len(items) - limit} more" if len(items) > limit else ""
    return f"passed over {len(items)} entr{'y' if len(items) == 1 else 'ies'} named like images: {shown}{more}"


__all__ = ["extract_features", "ExtractReport", "FEATURES_FORMAT", "features_config", "wireframe_entry",
           "failure_summary", "ignored_summary", "image_fingerprint", "image_unchanged"]
