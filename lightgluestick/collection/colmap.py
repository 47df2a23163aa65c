"""Image collections to COLMAP (optional extra ``[sfm]``: ``pip install ".[sfm]"``, which installs pycolmap).

>>> from lightgluestick.collection.colmap import to_colmap, reconstruct
>>> report = to_colmap("features.h5", "matches.h5", "database.db", image_dir="images/")
>>> summary = reconstruct("images/", "rec/", pairs="sequential:5")   # extract, match, to_colmap, mapping
>>> print(summary.table())

:func:`to_colmap` writes the stored features and matches into a COLMAP database (cameras by
``camera_mode``, EXIF focal length as a prior when ``image_dir`` is given, else ``focal_factor * max(W, H)``;
images in sorted order, ids 1, 2, ...; keypoints = all nodes **plus 0.5**, COLMAP's pixel convention; the
point matches of ``matches0`` with at least ``min_matches``, each pair once under
``pair_id = 2147483647 * min(id1, id2) + max(id1, id2)``; with ``verify``, ``pycolmap.verify_matches``).
The database is written under a temporary name and renamed at the end. Details: docs/collections.md.
:func:`reconstruct` chains :func:`~lightgluestick.collection.extract_features`, the pairs,
:func:`~lightgluestick.collection.match_pairs`, :func:`to_colmap` and ``pycolmap.incremental_mapping``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..durable import OutputLock, check_output_kind, move_durably, replace_durably, same_file, storage_error
from .checks import check_pair_arrays, check_pair_fingerprints, keypoints_fingerprint, read_image_group
from .match import MATCHES_FORMAT, FeaturesFile
from .names import describe_names, image_names, scan_images
from .store import first_line, iter_entries, parts_dir

PathLike = str | os.PathLike

#: COLMAP's largest image id + 1 (``kMaxNumImages``), the factor of its pair ids
#: (``colmap/scene/database.h``: ``pair_id = kMaxNumImages * image_id1 + image_id2`` with ``id1 < id2``).
COLMAP_MAX_NUM_IMAGES = 2147483647

CAMERA_MODES = ("auto", "single", "per_image")

SFM_HINT = 'pip install ".[sfm]"'


def import_pycolmap():
    """pycolmap, or an ImportError that says how to install it (the optional extra ``[sfm]``)."""
    try:
        import pycolmap
    except ImportError as exc:
        raise ImportError(f"the COLMAP export needs pycolmap, which is not installed ({first_line(exc)}): "
                          f"install the extra with {SFM_HINT} (or 'pip install pycolmap')") from None
    return pycolmap


def _not_a_folder(root: Path) -> str:
    return f"images folder not found: '{root}'" if not root.exists() else f"'{root}' is not a folder"


def colmap_pair_id(image_id0: int, image_id1: int) -> int:
    """COLMAP's id of the pair of two image ids (order-free): ``2147483647 * min + max``."""
    a, b = (image_id0, image_id1) if image_id0 < image_id1 else (image_id1, image_id0)
    return COLMAP_MAX_NUM_IMAGES * int(a) + int(b)


@dataclass
class ColmapConfig:
    """Every default of the COLMAP export, in one place.

    Attributes:
        camera_model: a COLMAP camera model name (``SIMPLE_RADIAL``, ``PINHOLE``, ``OPENCV``, ...).
        camera_mode: ``"auto"``, ``"single"`` or ``"per_image"`` (module docstring).
        focal_factor: the focal length prior without EXIF, in units of the longer image side.
        min_matches: pairs with fewer point matches are not written.
        verify, max_error: run COLMAP's two-view verification, its RANSAC threshold (px).
        min_inlier_ratio, max_num_trials: RANSAC's lowest expected inlier ratio and most trials (hloc: 0.1,
            20000).
    """

    camera_model: str = "SIMPLE_RADIAL"
    camera_mode: str = "auto"
    focal_factor: float = 1.2
    min_matches: int = 15
    verify: bool = True
    max_error: float = 4.0
    min_inlier_ratio: float = 0.1
    max_num_trials: int = 20000

    def validate(self) -> ColmapConfig:
        pycolmap = import_pycolmap()
        models = [m for m in pycolmap.CameraModelId.__members__ if m != "INVALID"]
        if not isinstance(self.camera_model, str) or self.camera_model.upper() not in models:
            raise ValueError(f"unknown COLMAP camera model {self.camera_model!r}; choose one of {', '.join(models)}")
        self.camera_model = self.camera_model.upper()
        if self.camera_mode not in CAMERA_MODES:
            raise ValueError(f"camera_mode must be one of {', '.join(CAMERA_MODES)}, got {self.camera_mode!r}")
        for name, lo in (("focal_factor", 0.0), ("max_error", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not v > lo:
                raise ValueError(f"{name} must be a number > {lo:g}, got {v!r}")
        if isinstance(self.min_inlier_ratio, bool) or not isinstance(self.min_inlier_ratio, (int, float)) \
                or not 0 < self.min_inlier_ratio <= 1:
            raise ValueError(f"min_inlier_ratio must be in (0, 1], got {self.min_inlier_ratio!r}")
        for name, lo in (("min_matches", 1), ("max_num_trials", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        if not isinstance(self.verify, bool):
            raise TypeError(f"verify must be True or False, got {self.verify!r}")
        return self


@dataclass
class ColmapReport:
    """What :func:`to_colmap` wrote: ``images``, ``cameras``, ``keypoints`` (all images), ``pairs`` written
    and their point ``matches``, ``verified`` pairs (None without verification), ``few_matches`` (pairs
    left out, under ``min_matches``), ``failed`` ``{image: reason}`` (images extract could not read, left
    out with their pairs), ``exif_focal`` (images whose focal length came from EXIF), ``dropped``
    ``{pair group: reason}`` (pairs left out: without ``matches0``, with a recorded error, self-pairs),
    ``names`` (the images written, id = index + 1), ``path``, ``seconds``."""

    path: Path
    images: int = 0
    cameras: int = 0
    keypoints: int = 0
    pairs: int = 0
    matches: int = 0
    verified: int | None = None
    few_matches: int = 0
    failed: dict[str, str] = field(default_factory=dict)
    exif_focal: int = 0
    dropped: dict[str, str] = field(default_factory=dict)
    names: list[str] = field(default_factory=list)
    seconds: float = 0.0


@contextmanager
def colmap_log(verbose: bool) -> Iterator[None]:
    """COLMAP's own log (glog, on stderr) at INFO when ``verbose``, else warnings and errors only."""
    pycolmap = import_pycolmap()
    old = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 0 if verbose else 1
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _matches_file(path: Path, feats: FeaturesFile):
    """The open ``matches.h5`` (h5py.File), checked: written by match-pairs from these features."""
    import h5py

    if not path.is_file():
        hint = (f" ('{parts_dir(path)}' exists: an interrupted match-pairs; run it again to finish the file)"
                if parts_dir(path).is_dir() else "")
        raise ValueError(f"matches file not found: '{path}'{hint}" if not path.exists()
                         else f"matches '{path}' is not a file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"matches file '{path}' cannot be read by HDF5 ({first_line(exc)})") from None
    fmt = f.attrs.get("format")
    try:
        config = json.loads(f.attrs["config"]) if "config" in f.attrs else None
    except (TypeError, ValueError):
        config = None
    if fmt != MATCHES_FORMAT or not isinstance(config, dict):
        f.close()
        raise ValueError(f"'{path}' is not a matches file of 'lightgluestick match-pairs' "
                         f"(format {fmt!r}, expected {MATCHES_FORMAT!r})")
    if config.get("features") != feats.config:
        ours, theirs = feats.config.get("frontend", {}), (config.get("features") or {}).get("frontend", {})
        keys = sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))
        what = f" (front-end options that differ: {', '.join(keys[:4])})" if keys else ""
        f.close()
        raise ValueError(f"'{path}' was matched from features of another configuration than '{feats.path}'{what}: "
                         f"match these features again (match-pairs --features {feats.path})")
    return f


def _pairs_without_matches(mf) -> dict[str, str]:
    """``{group: reason}`` of the pair groups (``name0`` / ``name1`` attributes) of an open matches file
    that hold no ``matches0`` dataset and no recorded error."""
    import h5py

    found: dict[str, str] = {}

    def visit(name: str, obj) -> None:
        if (isinstance(obj, h5py.Group) and "name0" in obj.attrs and "name1" in obj.attrs
                and not isinstance(obj.get("matches0"), h5py.Dataset) and "error" not in obj.attrs):
            found[name] = "no 'matches0' dataset"

    mf.visititems(visit)
    return found


def _read_pairs(mf, feats: FeaturesFile, dropped: dict[str, str]) -> list[tuple[str, str, str]]:
    """``(name0, name1, group)`` of every pair of an open matches file, checked against the features; the
    groups left out go into ``dropped`` (``{group: reason}``: no ``matches0``, an error match-pairs
    recorded)."""
    rows = []
    dropped.update(_pairs_without_matches(mf))
    for group, err in iter_entries(mf, "matches0"):
        if err is not None:
            dropped[group] = f"match-pairs recorded an error: {err}"
            continue
        g = mf[group]
        n0, n1 = g.attrs.get("name0"), g.attrs.get("name1")
        if not isinstance(n0, str) or not isinstance(n1, str):
            raise ValueError(f"matches file: pair group '{group}' has no name0/name1 attributes (not written by "
                             f"'lightgluestick match-pairs')")
        rows.append((n0, n1, group))
    missing = sorted({n for n0, n1, _ in rows for n in (n0, n1) if n not in feats.entries})
    if missing:
        raise ValueError(f"the matches name {len(missing)} image(s) not in the features file '{feats.path}': "
                         f"{describe_names(missing)}")
    return rows


def _exif_focal(pycolmap, path: Path, size: tuple[int, int]) -> float | None:
    """The focal length in px from the EXIF of ``path`` (COLMAP's reader), scaled to ``size``; None if absent."""
    try:
        cam = pycolmap.infer_camera_from_image(str(path))
    except Exception:  # a file COLMAP's reader cannot decode: no EXIF prior, the default focal is used
        return None
    if not cam.has_prior_focal_length:
        return None
    # EXIF orientation may swap the sides; the focal length in px of the longer side is unchanged
    return float(cam.focal_length) * max(size) / max(int(cam.width), int(cam.height))


def _cameras(pycolmap, names: Sequence[str], sizes: dict[str, tuple[int, int]], cfg: ColmapConfig,
             image_dir: Path | None) -> tuple[list[Any], dict[str, int], int]:
    """The cameras (pycolmap.Camera, ids 1..C), the camera index of each image, the count of EXIF focals."""
    focal: dict[str, float | None] = {}
    for n in names:
        focal[n] = _exif_focal(pycolmap, image_dir / n, sizes[n]) if image_dir is not None else None
    if cfg.camera_mode == "single":
        found = sorted({sizes[n] for n in names})
        if len(found) > 1:
            raise ValueError(f"camera_mode 'single' needs one image size, the images have {len(found)}: "
                             f"{', '.join(f'{w}x{h}' for w, h in found[:4])}; use 'auto' or 'per_image'")
    keys: dict[Any, int] = {}
    of_image: dict[str, int] = {}
    cameras: list[Any] = []
    for n in names:
        w, h = sizes[n]
        f = focal[n]
        key = n if cfg.camera_mode == "per_image" else ((w, h) if cfg.camera_mode == "single"
                                                        else (w, h, None if f is None else round(f, 3)))
        if key not in keys:
            cam = pycolmap.Camera.create_from_model_name(len(cameras) + 1, cfg.camera_model,
                                                         f if f is not None else cfg.focal_factor * max(w, h), w, h)
            cam.has_prior_focal_length = f is not None
            keys[key] = len(cameras)
            cameras.append(cam)
        of_image[n] = keys[key]
    return cameras, of_image, sum(f is not None for f in focal.values())


def check_one_to_one(matches0: np.ndarray, where: str) -> None:
    """Every keypoint of image 1 is the match of at most one keypoint of image 0 (what a matcher's mutual
    assignment gives and COLMAP's two-view geometry assumes); else a ValueError naming ``where``."""
    m = np.asarray(matches0).reshape(-1)
    m = m[m >= 0]
    targets, counts = np.unique(m, return_counts=True)
    if len(targets) != len(m):
        shared = targets[counts > 1]
        raise ValueError(f"{where}, key 'matches0': not one-to-one: {len(shared)} keypoint(s) of image 1 are the "
                         f"match of several keypoints of image 0 (e.g. keypoint {int(shared[0])}, "
                         f"{int(counts[counts > 1][0])} times)")


def point_matches(matches0: np.ndarray) -> np.ndarray:
    """``[M, 2]`` uint32 node index pairs (``i``, ``matches0[i]``) of the matched nodes of image 0, from
    ``matches0 [N0]`` (-1 = unmatched)."""
    m = np.asarray(matches0).reshape(-1).astype(np.int64)
    i = np.flatnonzero(m >= 0)
    return np.stack([i, m[i]], axis=1).astype(np.uint32)


def to_colmap(
    features: PathLike,
    matches: PathLike,
    database: PathLike,
    image_dir: PathLike | None = None,
    config: ColmapConfig | None = None,
    *,
    overwrite: bool = False,
    verbose: bool = False,
    progress: bool = True,
    **options: Any,
) -> ColmapReport:
    """Write the keypoints and point matches of ``features.h5`` (``extract``) and ``matches.h5``
    (``match-pairs`` on these features; another configuration is refused) into the COLMAP SQLite
    ``database`` as the module docstring says, and return the :class:`ColmapReport`.

    ``image_dir``: the images folder, for EXIF focal lengths (None: the ``focal_factor`` prior for all).
    ``config``: a :class:`ColmapConfig`, else built from ``options``. An existing database is refused unless
    ``overwrite``; ``verbose`` shows COLMAP's log (else warnings only), ``progress`` tqdm bars.

    The database is never one of the inputs (features, matches, the images; by path and by inode), it is
    written by one process at a time (the lock ``<database>.lock``) and replaced only by a whole new one.
    Every dataset read is checked (keypoints finite, image sizes positive, ``matches0`` against both node
    counts, the pairs' fingerprints against the features): a ValueError names the file, group and key.
    """
    if config is None:
        config = ColmapConfig(**options)
    elif options:
        raise TypeError("pass either a config or COLMAP options, not both")
    elif not isinstance(config, ColmapConfig):
        raise TypeError(f"config must be a ColmapConfig, got {type(config).__name__}")
    cfg = replace(config).validate()
    pycolmap = import_pycolmap()
    t0 = time.perf_counter()
    database = Path(database)
    if database.is_dir():
        raise ValueError(f"database '{database}' is a folder, not a file")
    root = None
    if image_dir is not None:
        root = Path(image_dir)
        if not root.is_dir():
            raise ValueError(_not_a_folder(root))
    for what, p in (("matches file", Path(matches)), ("features file", Path(features))):
        if same_file(p, database):
            raise ValueError(f"database '{database}' is the {what} '{p}': refusing to overwrite an input")
    if not database.resolve().parent.is_dir():
        raise ValueError(f"database folder does not exist: '{database.resolve().parent}'")

    with ExitStack() as stack:
        feats = stack.enter_context(FeaturesFile(features))
        if root is not None:  # the images are inputs too (a database named like one of them, a link to one)
            for n, _ in feats.entries.items():
                if same_file(root / n, database):
                    raise ValueError(f"database '{database}' is the input image '{n}' of '{root}': refusing to "
                                     f"overwrite an input")
        check_output_kind(database, "sqlite", "database")  # an image or a document is never replaced
        if database.exists() and not overwrite:
            raise ValueError(f"database '{database}' exists: pass --overwrite (overwrite=True) to replace it, "
                             f"or choose another file")
        lock = OutputLock(database).acquire()
        stack.callback(lock.release)
        report = _write_database(stack, pycolmap, feats, Path(matches), database, root, cfg, verbose, progress)
    report.seconds = time.perf_counter() - t0
    return report


def _write_database(stack: ExitStack, pycolmap, feats: FeaturesFile, matches: Path, database: Path,
                    root: Path | None, cfg: ColmapConfig, verbose: bool, progress: bool) -> ColmapReport:
    """The body of :func:`to_colmap` once its inputs are open and checked and the database is locked."""
    import h5py
    from tqdm import tqdm

    mf = _matches_file(matches, feats)
    stack.callback(mf.close)
    report = ColmapReport(path=database)
    rows = _read_pairs(mf, feats, report.dropped)
    report.failed = {n: e for n, e in feats.entries.items() if e is not None}
    names = sorted(n for n, e in feats.entries.items() if e is None)
    if not names:
        raise ValueError(f"the features file '{feats.path}' holds no usable image")
    if root is not None:
        absent = [n for n in names if not (root / n).is_file()]
        if absent:
            raise ValueError(f"{len(absent)} image(s) of the features file are not in '{root}': "
                             f"{describe_names(absent)} (is --images the folder extract read?)")
    if cfg.verify:
        check_verifiable_names(pycolmap, names)
    image_id = {n: k + 1 for k, n in enumerate(names)}  # sorted names -> ids 1..I
    ff = h5py.File(feats.path, "r")
    stack.callback(ff.close)
    keypoints: dict[str, np.ndarray] = {}
    sizes: dict[str, tuple[int, int]] = {}
    for n in names:  # every image checked: finite keypoints [N, 2], a positive size
        arrays, _ = read_image_group(ff, n, ("keypoints", "image_size"), file=feats.path)
        keypoints[n] = arrays["keypoints"].astype(np.float32).reshape(-1, 2)
        sizes[n] = tuple(int(v) for v in arrays["image_size"])
    fingerprints = {n: keypoints_fingerprint(kp) for n, kp in keypoints.items()}

    # the pairs to write: usable images, one order per pair, at least min_matches point matches
    todo: list[tuple[str, str, np.ndarray]] = []
    seen = set()
    for n0, n1, group in rows:
        if n0 == n1:
            report.dropped[group] = f"a self-pair ('{n0}' with itself)"
            continue
        if n0 not in image_id or n1 not in image_id:  # an image extract could not read: in report.failed
            continue
        where = f"'{mf.filename}', group '{group}'"
        check_pair_fingerprints(mf[group].attrs, fingerprints[n0], fingerprints[n1], where, n0, n1, feats.path)
        d = mf[group].get("matches0")
        if not isinstance(d, h5py.Dataset):
            raise ValueError(f"{where}, key 'matches0': missing (not a dataset of this group)")
        m0 = d[()]
        check_pair_arrays({"matches0": m0}, where, len(keypoints[n0]), len(keypoints[n1]))
        check_one_to_one(m0, where)
        pid = colmap_pair_id(image_id[n0], image_id[n1])
        if pid in seen:
            continue
        seen.add(pid)
        m = point_matches(m0)
        if len(m) < cfg.min_matches:
            report.few_matches += 1
            continue
        todo.append((n0, n1, m))
    if not todo:
        raise ValueError(f"no pair of '{mf.filename}' has {cfg.min_matches} or more point matches "
                         f"({len(rows)} pair(s) in the file): nothing for COLMAP to reconstruct")

    cameras, of_image, report.exif_focal = _cameras(pycolmap, names, sizes, cfg, root)
    try:
        tmp_dir = Path(tempfile.mkdtemp(prefix=f".{database.name}.tmp", dir=database.resolve().parent))
    except OSError as exc:
        raise (storage_error(exc, database) or exc) from None
    tmp = tmp_dir / database.name
    try:
        # one transaction: one commit for the whole database, not one per row
        with pycolmap.Database.open(str(tmp)) as db, pycolmap.DatabaseTransaction(db):
            for cam in cameras:
                db.write_camera(cam, use_camera_id=True)
            for n in tqdm(names, desc="to-colmap images", unit="img", disable=not progress,
                          dynamic_ncols=True):
                cam = cameras[of_image[n]]
                db.write_image(pycolmap.Image(name=n, camera_id=cam.camera_id, image_id=image_id[n]),
                               use_image_id=True)
                kp = keypoints[n] + 0.5
                db.write_keypoints(image_id[n], np.ascontiguousarray(kp))
                report.keypoints += len(kp)
            for n0, n1, m in tqdm(todo, desc="to-colmap pairs", unit="pair", disable=not progress,
                                  dynamic_ncols=True):
                db.write_matches(image_id[n0], image_id[n1], m)
                report.matches += len(m)
        report.images, report.cameras, report.pairs = len(names), len(cameras), len(todo)
        if cfg.verify:
            opts = pycolmap.TwoViewGeometryOptions()
            opts.min_num_inliers = cfg.min_matches
            opts.ransac.max_error = float(cfg.max_error)
            opts.ransac.min_inlier_ratio = float(cfg.min_inlier_ratio)
            opts.ransac.max_num_trials = int(cfg.max_num_trials)
            with colmap_log(verbose):
                if _verifies_without_pairs_file(pycolmap):  # every matched pair of the database, by id
                    pycolmap.geometric_verification(str(tmp), two_view_geometry_options=opts)
                else:
                    pairs_txt = tmp_dir / "pairs.txt"
                    pairs_txt.write_text("".join(f"{a} {b}\n" for a, b, _ in todo))
                    pycolmap.verify_matches(str(tmp), str(pairs_txt), opts)
            with pycolmap.Database.open(str(tmp)) as db:
                report.verified = int(db.num_verified_image_pairs())
        replace_durably(tmp, database)
    except Exception as exc:  # a full disk reaches us from SQLite (through pycolmap) or from the OS
        err = storage_error(exc, database) or _sqlite_storage_error(exc, tmp_dir, database)
        if err is not None:
            raise err from None
        raise
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    report.names = names
    return report


def _verifies_without_pairs_file(pycolmap) -> bool:
    """True when this pycolmap verifies every matched pair of a database (``geometric_verification`` with
    its default ``ExistingMatchedPairingOptions``), so no pairs list of names is needed."""
    return hasattr(pycolmap, "geometric_verification") and hasattr(pycolmap, "ExistingMatchedPairingOptions")


def check_verifiable_names(pycolmap, names) -> None:
    """Names with whitespace cannot go through the pairs list an older pycolmap's verification reads (space
    separated): a ValueError naming them there; a pycolmap that verifies without the list takes any name."""
    if _verifies_without_pairs_file(pycolmap):
        return
    spaced = [n for n in names if any(c.isspace() for c in n)]
    if spaced:
        raise ValueError(f"this pycolmap ({getattr(pycolmap, '__version__', '?')}) verifies through a pairs list, "
                         f"which cannot name images with spaces: {describe_names(spaced)} (rename them, "
                         f"upgrade pycolmap, or --no-verify)")


def _sqlite_storage_error(exc: BaseException, tmp_dir: Path, database: Path):
    """SQLite (through pycolmap) reports a write the OS refused without the cause ("disk I/O error", "no
    registered database factory succeeded"): when the folder takes no more (a 1 MB probe write fails with
    "no space" / "file too large"), say so."""
    if not isinstance(exc, (OSError, RuntimeError)):
        return None
    probe = tmp_dir / ".space-probe"
    try:
        with open(probe, "wb") as fh:
            fh.write(b"\0" * (1 << 20))
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as probe_exc:
        return storage_error(probe_exc, database)
    finally:
        if probe.exists():
            probe.unlink()
    return None


# ---------------------------------------------------------------------------------------------- reconstruct
@dataclass
class ReconstructionSummary:
    """What :func:`reconstruct` produced: ``registered`` of ``images`` images in the largest model
    (``sparse/0``), its ``points`` (3D points), ``reprojection_error`` (mean, px), ``track_length`` (mean
    observations per point), ``models`` (count), ``unregistered`` images, ``failed`` ``{image: reason}``
    (images extract could not read), the :class:`ColmapReport` of the database, ``seconds``
    per step and the ``out`` folder."""

    out: Path
    images: int = 0
    registered: int = 0
    points: int = 0
    reprojection_error: float = float("nan")
    track_length: float = float("nan")
    observations_per_image: float = float("nan")
    models: int = 0
    unregistered: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    colmap: ColmapReport | None = None
    seconds: dict[str, float] = field(default_factory=dict)

    def table(self) -> str:
        """A Markdown table of the figures; a mean that has no value (no model, or a model without points)
        reads "none (no model)" or "none (no 3D point)", never "nan"."""
        c = self.colmap
        empty = "none (no model)" if self.registered == 0 else "none (no 3D point)"

        def mean(v: float, fmt: str) -> str:
            return empty if math.isnan(v) else format(v, fmt)

        rows = [
            ("images registered / total", f"{self.registered} / {self.images}"),
            ("3D points", f"{self.points}"),
            ("mean reprojection error (px)", mean(self.reprojection_error, ".3f")),
            ("mean track length", mean(self.track_length, ".2f")),
            ("mean observations per image", mean(self.observations_per_image, ".1f")),
            ("models", f"{self.models}"),
        ]
        if c is not None:
            rows[1:1] = [("pairs written / verified", f"{c.pairs} / {c.verified if c.verified is not None else '-'}"),
                         ("cameras", f"{c.cameras}")]
        rows.append(("seconds (" + ", ".join(self.seconds) + ")",
                     " + ".join(f"{v:.1f}" for v in self.seconds.values())))
        w = max(len(k) for k, _ in rows)
        lines = [f"| {'figure'.ljust(w)} | value |", f"|{'-' * (w + 2)}|-------|"]
        lines += [f"| {k.ljust(w)} | {v} |" for k, v in rows]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The figures as JSON-ready values (NaN, for no model, becomes None)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("colmap", "out")}
        d = {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in d.items()}
        d["out"] = str(self.out)
        if self.colmap is not None:
            d["colmap"] = {f.name: getattr(self.colmap, f.name) for f in fields(self.colmap) if f.name != "path"}
        return d


def summarise(rec, images: int, names: Sequence[str]) -> dict[str, Any]:
    """The summary figures of a ``pycolmap.Reconstruction`` (``images``: the total; ``names``: all images)."""
    reg = {rec.images[i].name for i in rec.reg_image_ids()}
    return dict(
        images=images, registered=len(reg), points=int(rec.num_points3D()),
        reprojection_error=float(rec.compute_mean_reprojection_error()),
        track_length=float(rec.compute_mean_track_length()),
        observations_per_image=float(rec.compute_mean_observations_per_reg_image()),
        unregistered=sorted(n for n in names if n not in reg),
    )


def reconstruct(
    images: PathLike,
    out: PathLike,
    pairs: str | PathLike = "exhaustive",
    *,
    image_list: PathLike | None = None,
    colmap: ColmapConfig | None = None,
    min_model_size: int | None = None,
    overwrite: bool = False,
    verbose: bool = False,
    progress: bool = True,
    num_workers: int = 2,
    batch_size: int | None = None,
    weights: Any = None,
    rotations: Any = None,
    **frontend_options: Any,
) -> ReconstructionSummary:
    """Reconstruct a small image collection: ``extract`` -> pairs -> ``match-pairs`` -> :func:`to_colmap` ->
    ``pycolmap.incremental_mapping``.

    Writes ``OUT/features.h5``, ``OUT/matches.h5`` (resumed when they exist with the same configuration),
    ``OUT/database.db`` and the models in COLMAP's binary layout, by size ``OUT/sparse/0/`` (``cameras.bin``,
    ``images.bin``, ``points3D.bin``, ``rigs.bin``, ``frames.bin``), ``OUT/sparse/1/``, ... An existing
    ``database.db`` or ``sparse/`` is refused unless ``overwrite`` (which also recomputes the HDF5 files);
    each output is replaced only by a whole new version (the old ``sparse/`` stays until the new one is
    written); one run per ``OUT`` (lock ``<OUT>.lock``). Checked first: the image names (no spaces where
    this pycolmap verifies through a pairs list), that no output is an input image.

    Args:
        images, out: the images folder and the output folder (created).
        pairs: ``"exhaustive"``, ``"sequential:N"`` or a pairs file (``name0 name1`` per line).
        image_list: optional file naming the images to use (default: every image file under ``images``).
        colmap: a :class:`ColmapConfig` (None: its defaults).
        min_model_size: the fewest registered images of a second, third, ... model that COLMAP keeps (None:
            COLMAP's 10; COLMAP lowers it to 80 % of the images of a small collection and always keeps the
            first model).
        overwrite, verbose, progress: as in :func:`to_colmap`.
        num_workers: decoding processes of ``extract``; batch_size, weights: as in ``match_pairs``.
        rotations: the quarter turns of ``extract``'s rotation search (each image's turn decided once,
            against the reference image; :mod:`lightgluestick.collection.extract`), or None.
        **frontend_options: :class:`~lightgluestick.frontend.FrontendConfig` fields (``resize``, ...).

    Returns:
        a :class:`ReconstructionSummary` (``registered == 0`` when COLMAP found no initial pair).
    """
    pycolmap = import_pycolmap()
    colmap = replace(colmap or ColmapConfig()).validate()
    if min_model_size is not None and (isinstance(min_model_size, bool) or not isinstance(min_model_size, int)
                                       or min_model_size < 1):
        raise ValueError(f"min_model_size must be None or an integer >= 1, got {min_model_size!r}")
    root = Path(images)
    if not root.is_dir():
        raise ValueError(_not_a_folder(root))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out '{out}' is a file, not a folder")
    probe = Path(os.path.abspath(out)).parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"--out '{out}': '{probe}' (in its path) is a file, not a folder")
    db_path, sparse = out / "database.db", out / "sparse"
    existing = [p for p in (out / "features.h5", out / "matches.h5", db_path) if p.is_file()]
    pictures = [root / n for n in scan_images(root)[0]] if existing else []
    for p in existing:
        if any(same_file(p, q) for q in pictures):
            raise ValueError(f"'{p}' is an input image of '{root}': refusing to overwrite an input; choose "
                             f"another --out")
    if not overwrite:
        there = [p for p in (db_path, sparse) if p.exists()]
        if there:
            raise ValueError(f"'{there[0]}' exists: pass --overwrite (overwrite=True) to rebuild the outputs in "
                             f"'{out}', or choose another folder")
    if rotations is not None:
        from ..rotation import check_rotations

        frontend_options = dict(frontend_options, rotations=check_rotations(rotations))
    names, _ = image_names(root, image_list)  # before any work: the names COLMAP will be given
    if colmap.verify:
        check_verifiable_names(pycolmap, names)
    for n in names:  # an output that would be created in the place of a listed image
        for p in (out / "features.h5", out / "matches.h5", db_path):
            if same_file(root / n, p):
                raise ValueError(f"'{p}' is the input image '{n}': refusing to overwrite an input; choose "
                                 f"another --out")
    out.mkdir(parents=True, exist_ok=True)
    with OutputLock(out):
        return _reconstruct(pycolmap, root, out, pairs, image_list, colmap, min_model_size, overwrite, verbose,
                            progress, num_workers, batch_size, weights, frontend_options)


def _reconstruct(pycolmap, root: Path, out: Path, pairs, image_list, colmap: ColmapConfig,
                 min_model_size: int | None, overwrite: bool, verbose: bool, progress: bool, num_workers: int,
                 batch_size: int | None, weights: Any, frontend_options: dict[str, Any]) -> ReconstructionSummary:
    """The steps of :func:`reconstruct` once its inputs are checked and ``out`` is locked."""
    from .extract import extract_features
    from .match import match_pairs

    db_path, sparse = out / "database.db", out / "sparse"
    summary = ReconstructionSummary(out=out)

    t = time.perf_counter()
    ext = extract_features(root, out / "features.h5", image_list=image_list, num_workers=num_workers,
                           overwrite=overwrite, progress=progress, **frontend_options)
    summary.seconds["extract"] = time.perf_counter() - t
    summary.failed = dict(ext.failed)
    t = time.perf_counter()
    match_pairs(out / "features.h5", pairs, out / "matches.h5", batch_size=batch_size, weights=weights,
                device=frontend_options.get("device"), overwrite=overwrite, progress=progress)
    summary.seconds["match"] = time.perf_counter() - t
    t = time.perf_counter()
    report = to_colmap(out / "features.h5", out / "matches.h5", db_path, image_dir=root, config=colmap,
                       overwrite=True, verbose=verbose, progress=progress)
    summary.colmap = report
    summary.images = report.images
    summary.seconds["to-colmap"] = time.perf_counter() - t

    t = time.perf_counter()
    names = report.names
    opts = pycolmap.IncrementalPipelineOptions()
    if min_model_size is not None:
        opts.min_model_size = min_model_size
    work = Path(tempfile.mkdtemp(prefix=".sparse.tmp", dir=out))
    try:
        with colmap_log(verbose):
            models = pycolmap.incremental_mapping(str(db_path), str(root), str(work), opts)
        ranked = sorted(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()), reverse=True)
        new = work / "sparse"
        new.mkdir()
        for k, rec in enumerate(ranked):
            (new / str(k)).mkdir()
            rec.write_binary(str(new / str(k)))
        # the old models stay until the new ones are whole: moved aside, the new folder renamed in
        if sparse.exists():
            move_durably(sparse, work / "old")
        move_durably(new, sparse)
    except OSError as exc:
        raise (storage_error(exc, sparse) or exc) from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
    summary.seconds["mapping"] = time.perf_counter() - t
    summary.models = len(ranked)
    if ranked:
        for k, v in summarise(ranked[0], report.images, names).items():
            setattr(summary, k, v)
    else:
        summary.unregistered = names
    return summary


__all__ = ["to_colmap", "ColmapConfig", "ColmapReport", "reconstruct", "ReconstructionSummary", "colmap_pair_id",
           "point_matches", "import_pycolmap", "COLMAP_MAX_NUM_IMAGES", "CAMERA_MODES", "SFM_HINT"]
