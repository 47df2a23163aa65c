"""LightGlueStick as a line extractor and matcher of LIMAP 2 (PyPI ``pylimap``, import name ``limap``).

LIMAP detects segments itself, then asks an *extractor* to describe exactly those segments and a *matcher*
for line matches between neighbouring images (row indices into the segments). This module provides both,
with the methods and options of LIMAP 2's ``BaseDetector`` / ``BaseMatcher``; :func:`register` makes
LIMAP's ``get_extractor`` / ``get_matcher`` return them for the method name ``"lightgluestick"``
(LIMAP >= 2; LIMAP 1.x is refused). The classes work without LIMAP.

Conventions (details and the ``descinfo`` keys: docs/integrations.md "LIMAP 2"): images are read with
``cv2.imread`` as LIMAP's detectors read them; given segments are shifted by ``-pixel_offset`` (default
:data:`LSD_PIXEL_OFFSET` = 0.625 px, LIMAP's ``lsd`` at scale 0.8; ``0`` for a detector counting pixel
centres from 0); every given segment is one wireframe line, mapped back by ``descinfo["line_index"]``;
``n_jobs`` threads share one network; matches files are LIMAP's, read safely by :func:`read_matches_npy`.
"""

from __future__ import annotations

import io
import os
import pickle
import shutil
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple, Union

import numpy as np
import torch

from ..durable import replace_durably
from ..lines.lsd import PYTLSD_DEFAULTS
from .common import build_matcher, extract_with_segments, view_inputs

PathLike = Union[str, "os.PathLike[str]"]

#: LIMAP 2's ``lsd`` detector output (raw pytlsd at its default scale) minus the package convention
LSD_PIXEL_OFFSET = 0.5 / float(PYTLSD_DEFAULTS["scale"])

MODULE_NAME = "lightgluestick"

DESCINFO_KEYS = ("image_shape", "num_segs", "junctions", "junc_scores", "junc_desc", "num_junctions", "lines",
                 "line_scores", "lines_junc_idx", "line_index", "matcher_image_size")


class ExtractorOptions(NamedTuple):
    """The fields and defaults of LIMAP's ``BaseDetectorOptions`` (LIMAP's own dataclass works too). Unused:
    ``set_gray`` (the image is read in colour), ``max_num_2d_segs`` (the segments arrive capped),
    ``weight_path`` (weights are found by name, :mod:`lightgluestick.weights`)."""

    set_gray: bool = True
    max_num_2d_segs: int = 3000
    do_merge_lines: bool = False
    visualize: bool = False
    weight_path: Path | None = None


class MatcherOptions(NamedTuple):
    """The fields and defaults of LIMAP's ``BaseMatcherOptions`` (LIMAP's own dataclass works too):
    ``topk`` (0: the matcher's mutual matches; k > 0: for each line of image 1 its k best lines of image 2
    by ``raw_line_scores``), ``n_neighbors`` (only names the output folder), ``n_jobs`` (threads matching
    images at once; -1: one per CPU), ``weight_path`` (unused)."""

    topk: int = 0
    n_neighbors: int = 20
    n_jobs: int = 1
    weight_path: Path | None = None


# ---------------------------------------------------------------------------------------------- helpers
def _path(p: Any, what: str) -> Path:
    if isinstance(p, bool) or not isinstance(p, (str, os.PathLike)):
        raise TypeError(f"{what} must be a path (str or pathlib.Path), got {type(p).__name__}")
    return Path(p)


def _img_id(i: Any, what: str = "image id") -> int:
    if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
        raise TypeError(f"{what} must be an integer (LIMAP's image ids), got {i!r}")
    return int(i)


def _segments(segs: Any) -> np.ndarray:
    arr = np.asarray(segs, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 4), np.float64)
    if arr.ndim != 2 or arr.shape[1] not in (4, 5):
        raise ValueError(f"segs must be [N, 4] or [N, 5] (x1, y1, x2, y2[, score]), got shape {arr.shape}")
    if not np.isfinite(arr[:, :4]).all():
        raise ValueError("segs contain NaN or infinite coordinates")
    return arr[:, :4]


def read_image_as_limap(image_path: PathLike) -> np.ndarray:
    """``[H, W, 3]`` uint8 RGB of ``cv2.imread(image_path)`` (how LIMAP's detectors read the image)."""
    import cv2

    path = _path(image_path, "image_path")
    if not path.is_file():
        raise FileNotFoundError(f"image not found: '{path}'")
    img = cv2.imread(str(path))
    if img is None:
        raise ValueError(f"OpenCV cannot decode '{path}'")
    return np.ascontiguousarray(img[..., ::-1])


def _empty_folder(folder: Path, keep_out: Iterable[Path], what: str) -> None:
    """LIMAP's ``limapio.delete_folder`` (``shutil.rmtree``), refused when the folder holds an input."""
    if not folder.exists():
        return
    if not folder.is_dir():
        raise NotADirectoryError(f"{what} '{folder}' exists and is not a folder")
    root = folder.resolve()
    for p in keep_out:
        q = Path(p).resolve()
        if q == root or root in q.parents:
            raise ValueError(f"{what} '{folder}' would be emptied (skip_exists=False) but it holds the input "
                             f"'{p}': choose another output folder")
    shutil.rmtree(folder)


def _n_threads(n_jobs: Any) -> int:
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, (int, np.integer)) or not (n_jobs >= 1 or n_jobs == -1):
        raise ValueError(f"options.n_jobs must be an integer >= 1 or -1 (one per CPU), got {n_jobs!r}")
    return (os.cpu_count() or 1) if n_jobs == -1 else int(n_jobs)


# ------------------------------------------------------------------------- LIMAP's matches file, safely
#: the only globals a numpy ``.npy`` pickle of arrays needs (numpy >= 2 names, then numpy 1.x names)
_NUMPY_GLOBALS = {
    ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"), ("numpy.core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
}


class _ArraysOnlyUnpickler(pickle.Unpickler):
    """An unpickler that builds numpy arrays, dtypes and Python containers and nothing else: any other
    global (a function, a class) is refused before it is looked up, so nothing in the file runs."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _NUMPY_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refused to load '{module}.{name}': a LIMAP matches file holds only "
                                     f"numpy arrays in a dict")


def read_matches_npy(fname: PathLike) -> dict[int, np.ndarray]:
    """``{neighbour id: [n, 2] int64}`` from a matches file in LIMAP's format (``limapio.save_npy`` of a
    dict: a ``.npy`` of one pickled object), without executing code: the pickle may name only numpy's
    array constructors (:class:`_ArraysOnlyUnpickler`); anything else, or another layout, is a ValueError
    naming the file."""
    path = _path(fname, "fname")
    with open(path, "rb") as f:
        try:
            fmt = np.lib.format
            read_header = fmt.read_array_header_1_0 if fmt.read_magic(f) == (1, 0) else fmt.read_array_header_2_0
            dtype = read_header(f)[2]
        except ValueError as e:
            raise ValueError(f"'{path}' is not a .npy file: {e}") from None
        if dtype != np.dtype(object):
            raise ValueError(f"'{path}' holds a {dtype} array, not LIMAP's pickled matches dict")
        try:
            obj = _ArraysOnlyUnpickler(io.BytesIO(f.read())).load()
        except pickle.UnpicklingError as e:
            raise ValueError(f"'{path}': {e}") from None
        except Exception as e:  # a truncated or garbled stream
            raise ValueError(f"'{path}' is not a readable matches file ({type(e).__name__}: {e})") from None
    item = obj.item() if isinstance(obj, np.ndarray) and obj.dtype == object and obj.shape == () else obj
    if not isinstance(item, dict):
        raise ValueError(f"'{path}' does not hold a dict of matches (got {type(item).__name__})")
    out: dict[int, np.ndarray] = {}
    for k, v in item.items():
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise ValueError(f"'{path}': key {k!r} is not an image id")
        if not isinstance(v, np.ndarray) or v.dtype.kind not in "iu" or v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(f"'{path}': the matches of image {k} are not an [n, 2] integer array")
        out[int(k)] = v.astype(np.int64, copy=False)
    return out


def save_matches_npy(fname: PathLike, matches: Mapping[int, np.ndarray]) -> None:
    """Write ``matches`` in LIMAP's format (the file :func:`read_matches_npy` and ``limapio.read_npy``
    read), through a temporary file beside it, so a reader never sees half a file."""
    path = _path(fname, "fname")
    data = {_img_id(k, "neighbour id"): np.asarray(v, np.int64).reshape(-1, 2) for k, v in matches.items()}

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.save(f, np.array(data, dtype=object), allow_pickle=True)

    _write_beside(path, path.with_name(f".{path.name}.{os.getpid()}.tmp"), write)


def _write_beside(path: Path, tmp: Path, write: Callable[[Path], None]) -> None:
    """``write(tmp)``, then ``tmp`` replaces ``path`` durably; ``tmp`` never stays behind."""
    try:
        write(tmp)
        replace_durably(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


# ------------------------------------------------------------------------------------------- extractor
class LightGlueStickExtractor:
    """A LIMAP 2 line extractor (the ``BaseDetector`` methods an extractor needs).

    Args:
        options: LIMAP's ``BaseDetectorOptions`` or :class:`ExtractorOptions` (None: the defaults).
        device: None: CUDA when available.
        frontend: a ready :class:`~lightgluestick.frontend.Frontend` (else built from ``frontend_options``).
        pixel_offset: subtracted from the given segments' coordinates (module docstring).
        **frontend_options: :class:`~lightgluestick.frontend.FrontendConfig` fields (``features``,
            ``max_keypoints``, ``resize``, ...). ``max_lines`` does not apply: given segments are all used.
    """

    def __init__(self, options: Any = None, device: str | torch.device | None = None,
                 frontend: Any = None, pixel_offset: float = LSD_PIXEL_OFFSET, **frontend_options: Any) -> None:
        from ..frontend import Frontend

        self.options = options = ExtractorOptions() if options is None else options
        for name, default in ExtractorOptions._field_defaults.items():  # set_gray, max_num_2d_segs, ...
            setattr(self, name, getattr(options, name, default))
        if (isinstance(pixel_offset, bool) or not isinstance(pixel_offset, (int, float))
                or not np.isfinite(pixel_offset)):
            raise TypeError(f"pixel_offset must be a finite number, got {pixel_offset!r}")
        self.pixel_offset = float(pixel_offset)
        if frontend is None:
            if device is not None:
                frontend_options["device"] = device
            frontend = Frontend(**frontend_options)
        elif frontend_options or device is not None:
            raise TypeError("pass either a frontend or front-end options (and device), not both")
        self.frontend = frontend
        self.device = frontend.device

    # ------------------------------------------------------------------ LIMAP's extractor methods
    def get_module_name(self) -> str:
        return MODULE_NAME

    def extract(self, image_path: PathLike, segs: Any) -> dict[str, np.ndarray]:
        """The descinfo of ``segs`` ``[N, 4]`` or ``[N, 5]`` (x1, y1, x2, y2[, score] in LIMAP's detector
        pixels) in the image at ``image_path``."""
        arr = _segments(segs)  # checked before the image is decoded
        return self.compute_descinfo(read_image_as_limap(image_path), arr)

    def compute_descinfo(self, image: Any, segs: Any) -> dict[str, np.ndarray]:
        """The descinfo (module docstring) of ``segs`` in ``image`` (``[H, W]`` or ``[H, W, 3]`` RGB array,
        or anything :meth:`Frontend.extract` reads), ``segs`` in the pixels LIMAP's detector gives."""
        arr = _segments(segs)
        seg = (arr - self.pixel_offset).reshape(-1, 2, 2).astype(np.float32)
        fe = self.frontend
        wf, (w, h) = extract_with_segments(fe, image, seg)

        def f32(t: torch.Tensor) -> np.ndarray:
            return np.ascontiguousarray(t.detach().float().cpu().numpy())

        size = np.asarray(wf.image_size if not fe.official else (-1, -1), np.int64)
        return {
            "image_shape": np.asarray((int(h), int(w)), np.int64),
            "num_segs": np.asarray(len(arr), np.int64),
            "junctions": f32(wf.nodes),
            "junc_scores": f32(wf.node_scores),
            "junc_desc": f32(wf.node_descriptors.T),
            "num_junctions": np.asarray(int(wf.num_junctions), np.int64),
            "lines": arr.reshape(-1, 2, 2).astype(np.float32),
            "line_scores": f32(wf.line_scores),
            "lines_junc_idx": wf.lines_junc_idx.detach().cpu().numpy().astype(np.int64),
            "line_index": wf.line_index.detach().cpu().numpy().astype(np.int64),
            "matcher_image_size": size,
        }

    def get_segments_folder(self, output_folder: PathLike) -> Path:
        return _path(output_folder, "output_folder") / "segments"

    def get_descinfo_folder(self, output_folder: PathLike) -> Path:
        return _path(output_folder, "output_folder") / "descinfos" / self.get_module_name()

    def get_descinfo_fname(self, descinfo_folder: PathLike, img_id: int) -> Path:
        return _path(descinfo_folder, "descinfo_folder") / f"descinfo_{_img_id(img_id)}.npz"

    def save_descinfo(self, descinfo_folder: PathLike, img_id: int, descinfo: Mapping[str, Any]) -> None:
        _check_descinfo(descinfo, f"the descinfo of image {img_id}")
        folder = _path(descinfo_folder, "descinfo_folder")
        folder.mkdir(parents=True, exist_ok=True)
        fname = self.get_descinfo_fname(folder, img_id)
        _write_beside(fname, fname.with_name(f".{fname.stem}.{os.getpid()}.tmp.npz"),
                      lambda tmp: np.savez(tmp, **{k: np.asarray(v) for k, v in descinfo.items()}))

    def read_descinfo(self, descinfo_folder: PathLike, img_id: int) -> dict[str, np.ndarray]:
        fname = self.get_descinfo_fname(descinfo_folder, img_id)
        if not fname.is_file():
            raise FileNotFoundError(f"no descinfo for image {img_id!r}: '{fname}'")
        with np.load(fname, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        _check_descinfo(d, f"'{fname}'")
        return d

    def extract_all_images(self, output_folder: PathLike, image_paths: Mapping[int, PathLike],
                           all_2d_segs: Mapping[int, Any], skip_exists: bool = False) -> Path:
        """LIMAP's ``BaseDetector.extract_all_images``: ``descinfo_<id>.npz`` of ``all_2d_segs[id]`` in
        ``image_paths[id]`` for every id, in the returned ``output_folder/descinfos/lightgluestick`` (module
        docstring: Folders). Every input is checked before the folder is touched."""
        from tqdm import tqdm

        if not isinstance(image_paths, Mapping) or not isinstance(all_2d_segs, Mapping):
            raise TypeError("image_paths and all_2d_segs must be dicts keyed by image id "
                            f"(got {type(image_paths).__name__}, {type(all_2d_segs).__name__})")
        paths = {_img_id(i): _path(p, f"image_paths[{i}]") for i, p in image_paths.items()}
        missing = [i for i in paths if i not in all_2d_segs]
        if missing:
            raise ValueError(f"all_2d_segs has no segments for image id(s) {missing[:10]}")
        absent = [str(p) for p in paths.values() if not p.is_file()]
        if absent:
            raise FileNotFoundError(f"{len(absent)} image(s) not found, e.g. '{absent[0]}'")
        segs = {i: _segments(all_2d_segs[i]) for i in paths}
        folder = self.get_descinfo_folder(output_folder)
        if not skip_exists:
            _empty_folder(folder, paths.values(), "the descinfo folder")
        folder.mkdir(parents=True, exist_ok=True)
        for img_id, path in tqdm(list(paths.items()), desc="lightgluestick descinfo"):
            if skip_exists and self.get_descinfo_fname(folder, img_id).exists():
                continue
            self.save_descinfo(folder, img_id, self.extract(path, segs[img_id]))
        return folder


def _check_descinfo(d: Mapping[str, Any], which: str) -> None:
    missing = [k for k in DESCINFO_KEYS if k not in d]
    if missing:
        raise ValueError(f"{which} is not a descinfo of {MODULE_NAME!r} (missing {missing}); extract it with "
                         f"LightGlueStickExtractor")


# --------------------------------------------------------------------------------------------- matcher
class LightGlueStickLineMatcher:
    """A LIMAP 2 line matcher (the ``BaseMatcher`` methods LIMAP's ``line_ops`` and runners call).

    Args:
        extractor: the :class:`LightGlueStickExtractor` whose descinfos are matched.
        options: LIMAP's ``BaseMatcherOptions`` or :class:`MatcherOptions` (None: LIMAP's defaults).
        device: None: the extractor's device.
        weights, matcher: a checkpoint (None: the default of the extractor's features), or a built
            LightGlueStick instead.
        depth_confidence, width_confidence, filter_threshold: matcher options (-1 off; None: the
            checkpoint's). Defaults: no early exit, no pruning (reproducible).
    """

    def __init__(self, extractor: Any, options: Any = None, device: str | torch.device | None = None,
                 weights: Any = None, matcher: torch.nn.Module | None = None, depth_confidence: float | None = -1.0,
                 width_confidence: float | None = -1.0, filter_threshold: float | None = None) -> None:
        options = MatcherOptions() if options is None else options
        self.extractor = extractor
        for name, allowed, ok in (("topk", " >= 0", lambda v: v >= 0), ("n_neighbors", "", lambda v: True)):
            v = getattr(options, name, MatcherOptions._field_defaults[name])
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not ok(v):
                raise ValueError(f"options.{name} must be an integer{allowed}, got {v!r}")
            setattr(self, name, int(v))
        self.n_jobs = getattr(options, "n_jobs", 1)
        self._threads = _n_threads(self.n_jobs)
        self.weight_path = getattr(options, "weight_path", None)
        fe = getattr(extractor, "frontend", None)
        dev = device if device is not None else getattr(extractor, "device", None)
        if matcher is None:
            features = fe.config.features if fe is not None else "aliked"
            dim = fe.descriptor_dim if fe is not None else None
            matcher = build_matcher(weights, features, dim, dev, depth_confidence=depth_confidence,
                                    width_confidence=width_confidence, filter_threshold=filter_threshold)
        elif weights is not None:
            raise TypeError("pass either a matcher or weights, not both")
        else:
            from ..frontend import resolve_device

            matcher = matcher.to(resolve_device(dev)).eval()
        self.net = matcher
        self.device = next(matcher.parameters()).device

    # ------------------------------------------------------------------ LIMAP's matcher methods
    def get_module_name(self) -> str:
        return MODULE_NAME

    def check_compatibility(self, extractor: Any) -> bool:
        return extractor.get_module_name() == MODULE_NAME

    def _inputs(self, d0: Mapping[str, Any], d1: Mapping[str, Any]) -> dict[str, Any]:
        _check_descinfo(d0, "descinfo1")
        _check_descinfo(d1, "descinfo2")
        data: dict[str, Any] = {}
        for i, d in enumerate((d0, d1)):
            size = np.asarray(d["matcher_image_size"]).reshape(-1)
            data.update(view_inputs(i, d["junctions"], d["junc_scores"], np.asarray(d["junc_desc"]).T,
                                    d["lines_junc_idx"], d["line_scores"],
                                    None if size[0] < 0 else size.tolist(), self.device))
        return data

    @torch.inference_mode()
    def raw_line_scores(self, descinfo1: Mapping[str, Any], descinfo2: Mapping[str, Any]) -> np.ndarray:
        """The matcher's ``raw_line_scores`` ``[L1, L2]`` float32 (line similarity before the softmaxes),
        rows and columns in wireframe-line order (``descinfo["line_index"]`` maps them to segments)."""
        out = self.net(self._inputs(descinfo1, descinfo2))
        l0, l1 = len(descinfo1["line_index"]), len(descinfo2["line_index"])
        raw = out.get("raw_line_scores")
        if raw is None:
            return np.zeros((l0, l1), np.float32)
        return raw[0].float().cpu().numpy().reshape(l0, l1)

    @torch.inference_mode()
    def match_pair(self, descinfo1: Mapping[str, Any], descinfo2: Mapping[str, Any]) -> np.ndarray:
        """Line matches ``[n, 2]`` int64, rows ``(i, j)``: segment ``i`` of image 1, ``j`` of image 2 (rows of
        the ``segs`` given to :meth:`LightGlueStickExtractor.extract`). ``topk == 0``: the mutual matches
        (``line_matches0``), by ``i``; ``topk = k > 0``: for every line ``i`` its ``min(k, L2)`` best lines by
        ``raw_line_scores``, best first, grouped by ``i``, as LIMAP's GlueStick matcher does."""
        idx0 = np.asarray(descinfo1.get("line_index", []), np.int64).reshape(-1)
        idx1 = np.asarray(descinfo2.get("line_index", []), np.int64).reshape(-1)
        if self.topk == 0:
            out = self.net(self._inputs(descinfo1, descinfo2))
            lm = out.get("line_matches0")
            if lm is None or len(idx0) == 0 or len(idx1) == 0:
                return np.zeros((0, 2), np.int64)
            m = lm[0].cpu().numpy().astype(np.int64)
            i = np.nonzero(m > -1)[0]
            return np.stack([idx0[i], idx1[m[i]]], 1).astype(np.int64)
        raw = self.raw_line_scores(descinfo1, descinfo2)
        k = min(self.topk, raw.shape[1])
        if raw.shape[0] == 0 or k == 0:
            return np.zeros((0, 2), np.int64)
        best = torch.from_numpy(raw).topk(k, dim=1, largest=True, sorted=True).indices.numpy()
        rows = np.repeat(np.arange(raw.shape[0]), k)
        return np.stack([idx0[rows], idx1[best.reshape(-1)]], 1).astype(np.int64)

    def get_matches_folder(self, output_folder: PathLike) -> Path:
        return _path(output_folder, "output_folder") / f"{self.get_module_name()}_n{self.n_neighbors}_top{self.topk}"

    def read_descinfo(self, descinfo_folder: PathLike, idx: int) -> dict[str, np.ndarray]:
        return self.extractor.read_descinfo(descinfo_folder, idx)

    def get_match_filename(self, matches_folder: PathLike, idx: int) -> Path:
        return _path(matches_folder, "matches_folder") / f"matches_{_img_id(idx)}.npy"

    def save_match(self, matches_folder: PathLike, idx: int, matches: Mapping[int, np.ndarray]) -> None:
        """``{neighbour id: [n, 2] matches}`` in ``matches_<idx>.npy``, LIMAP's format (:func:`save_matches_npy`)."""
        folder = _path(matches_folder, "matches_folder")
        folder.mkdir(parents=True, exist_ok=True)
        save_matches_npy(self.get_match_filename(folder, idx), matches)

    def read_match(self, matches_folder: PathLike, idx: int) -> dict[int, np.ndarray]:
        """The matches :meth:`save_match` (or LIMAP) wrote for image ``idx``, read without running code
        (:func:`read_matches_npy`)."""
        return read_matches_npy(self.get_match_filename(matches_folder, idx))

    def _match_lists(self, output_folder: PathLike, lists: Mapping[int, list[int]], descinfo_folder: PathLike,
                     skip_exists: bool) -> Path:
        from tqdm import tqdm

        dfolder = _path(descinfo_folder, "descinfo_folder")
        if not dfolder.is_dir():
            raise FileNotFoundError(f"descinfo folder not found: '{dfolder}'")
        ids = sorted({i for i in lists} | {j for js in lists.values() for j in js})
        absent = [i for i in ids if not self.extractor.get_descinfo_fname(dfolder, i).is_file()]
        if absent:
            raise FileNotFoundError(f"no descinfo in '{dfolder}' for image id(s) {absent[:10]}")
        folder = self.get_matches_folder(output_folder)
        if not skip_exists:
            _empty_folder(folder, [dfolder], "the matches folder")
        folder.mkdir(parents=True, exist_ok=True)

        def one(img_id: int) -> None:
            if skip_exists and self.get_match_filename(folder, img_id).exists():
                return
            d0 = self.read_descinfo(dfolder, img_id)
            out = {ng: self.match_pair(d0, self.read_descinfo(dfolder, ng)) for ng in lists[img_id] if ng != img_id}
            self.save_match(folder, img_id, out)

        with ThreadPoolExecutor(self._threads) as pool:
            runs = map(one, lists) if self._threads == 1 else pool.map(one, lists)
            for _ in tqdm(runs, total=len(lists), desc="lightgluestick line matches"):
                pass
        return folder

    def match_all_neighbors(self, output_folder: PathLike, image_ids: Iterable[int], neighbors: Mapping[int, list[int]],
                            descinfo_folder: PathLike, skip_exists: bool = False) -> Path:
        """LIMAP's ``BaseMatcher.match_all_neighbors``: each image against its ``neighbors[img_id]``, one
        ``matches_<id>.npy`` each in the returned ``get_matches_folder(output_folder)`` (module docstring: Folders)."""
        ids = [_img_id(i) for i in image_ids]
        missing = [i for i in ids if i not in neighbors]
        if missing:
            raise ValueError(f"neighbors has no entry for image id(s) {missing[:10]}")
        lists = {i: [_img_id(j, "neighbour id") for j in neighbors[i]] for i in ids}
        return self._match_lists(output_folder, lists, descinfo_folder, skip_exists)

    def match_all_exhaustive_pairs(self, output_folder: PathLike, image_ids: Iterable[int], descinfo_folder: PathLike,
                                   skip_exists: bool = False) -> Path:
        """LIMAP's ``BaseMatcher.match_all_exhaustive_pairs``: each image against every other."""
        ids = [_img_id(i) for i in image_ids]
        return self._match_lists(output_folder, {i: ids for i in ids}, descinfo_folder, skip_exists)


# ------------------------------------------------------------------------------------ LIMAP's registry
#: what :func:`register` replaced: ``{(module name, attribute): original}``; restored by :func:`unregister`
_PATCHED: dict[tuple, Callable[..., Any]] = {}
_CONFIG: dict[str, Any] = {}


def _limap_line_modules() -> dict[str, Any]:
    """LIMAP 2's line modules (``limap.image.line``, its ``register_*`` and ``line_ops``), or an ImportError
    saying what was found instead."""
    import importlib
    import importlib.util

    try:
        import limap  # noqa: F401
    except ImportError:
        raise ImportError("LIMAP is not installed: pip install 'lightgluestick[limap]' (PyPI: pylimap >= 2)") from None
    try:
        mods = {n: importlib.import_module(f"limap.image.line.{n}") for n in ("register_detector", "register_matcher",
                                                                              "line_ops")}
        mods["package"] = importlib.import_module("limap.image.line")
    except ImportError as e:
        if importlib.util.find_spec("limap.line2d") is not None:
            raise ImportError("LIMAP 1.x found (limap.line2d): lightgluestick.integrations.limap.register() supports "
                              "LIMAP >= 2 (pip install 'pylimap>=2')") from None
        raise ImportError(f"this LIMAP has no limap.image.line registries ({e}); LIMAP >= 2 is needed") from None
    return mods


def register(*, device: str | torch.device | None = None, weights: Any = None,
             pixel_offset: float = LSD_PIXEL_OFFSET, **frontend_options: Any) -> None:
    """Add ``"lightgluestick"`` to LIMAP 2's extractor and matcher registries.

    LIMAP has no plug-in mechanism: its ``get_extractor(method, loptions)`` / ``get_matcher(method, loptions,
    extractor)`` are replaced, in every loaded ``limap`` module that holds them by name, by wrappers that build
    :class:`LightGlueStickExtractor` (``loptions.base_options``, ``device``, ``pixel_offset``,
    ``frontend_options``) / :class:`LightGlueStickLineMatcher` (``loptions.base_options``, ``weights``) for
    that name and call LIMAP's own for any other. The options are checked here by building one extractor;
    calling again replaces them; :func:`unregister` restores LIMAP's functions.
    """
    import sys

    mods = _limap_line_modules()
    LightGlueStickExtractor(device=device, pixel_offset=pixel_offset, **frontend_options)  # fail now, not in LIMAP
    _CONFIG.clear()
    _CONFIG.update(device=device, weights=weights, pixel_offset=pixel_offset, frontend_options=dict(frontend_options))
    orig_ext = _PATCHED.get(("limap.image.line.register_detector", "get_extractor"),
                            mods["register_detector"].get_extractor)
    orig_match = _PATCHED.get(("limap.image.line.register_matcher", "get_matcher"),
                              mods["register_matcher"].get_matcher)

    def get_extractor(method: str, loptions: Any) -> Any:
        if method == MODULE_NAME:
            return LightGlueStickExtractor(getattr(loptions, "base_options", loptions), device=_CONFIG["device"],
                                           pixel_offset=_CONFIG["pixel_offset"], **_CONFIG["frontend_options"])
        return orig_ext(method, loptions)

    def get_matcher(method: str, loptions: Any, extractor: Any) -> Any:
        if method == MODULE_NAME:
            if not isinstance(extractor, LightGlueStickExtractor):
                raise ValueError(f"LIMAP's matcher {MODULE_NAME!r} needs the extractor {MODULE_NAME!r} "
                                 f"(got {type(extractor).__name__}): set extractor_method='{MODULE_NAME}'")
            return LightGlueStickLineMatcher(extractor, getattr(loptions, "base_options", loptions),
                                             weights=_CONFIG["weights"])
        return orig_match(method, loptions, extractor)

    for attr, orig, new in (("get_extractor", orig_ext, get_extractor), ("get_matcher", orig_match, get_matcher)):
        new.__doc__ = (orig.__doc__ or "") + f"\n(with {MODULE_NAME!r} added by lightgluestick)"
        for name, mod in list(sys.modules.items()):
            if mod is None or not (name == "limap" or name.startswith("limap.")):
                continue
            cur = getattr(mod, attr, None)
            if cur is orig or getattr(cur, "_lightgluestick_wraps", None) is orig:
                _PATCHED.setdefault((name, attr), orig)
                new._lightgluestick_wraps = orig  # type: ignore[attr-defined]
                setattr(mod, attr, new)


def unregister() -> None:
    """Put back LIMAP's own ``get_extractor`` / ``get_matcher`` where :func:`register` replaced them."""
    import sys

    for (name, attr), orig in list(_PATCHED.items()):
        mod = sys.modules.get(name)
        if mod is not None:
            setattr(mod, attr, orig)
    _PATCHED.clear()
    _CONFIG.clear()


__all__ = ["LightGlueStickExtractor", "LightGlueStickLineMatcher", "ExtractorOptions", "MatcherOptions",
           "LSD_PIXEL_OFFSET", "MODULE_NAME", "DESCINFO_KEYS", "register", "unregister", "read_matches_npy",
           "save_matches_npy", "read_image_as_limap"]
