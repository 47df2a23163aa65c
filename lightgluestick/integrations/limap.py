"""LightGlueStick as a line extractor and matcher of LIMAP's ``line2d`` registry (cvg/limap).

LIMAP detects segments with its own detector (LSD, DeepLSD, ...; up to ``max_num_2d_segs`` = 3000 per
image), then asks an *extractor* for a description of exactly those segments and a *matcher* for line
matches between neighbouring images, as row indices into the segments. This module provides both, with
the methods and option fields of LIMAP's ``limap/line2d/base_detector.py`` (``BaseDetector``) and
``base_matcher.py`` (``BaseMatcher``) that its runners call, on the model of its GlueStick wrapper
(``limap/line2d/GlueStick/extractor.py``, ``matcher.py``), without importing LIMAP:

>>> from lightgluestick.integrations.limap import LightGlueStickExtractor, LightGlueStickLineMatcher
>>> extractor = LightGlueStickExtractor(max_keypoints=1024)           # front-end options
>>> descinfo = extractor.extract(camview, segs)                        # segs: [N, 5] x1 y1 x2 y2 score
>>> matcher = LightGlueStickLineMatcher(extractor, MatcherOptions(topk=0))
>>> matches = matcher.match_pair(descinfo0, descinfo1)                 # [n, 2] rows of segs0, segs1

Registering them in LIMAP (which has no plug-in mechanism): see the README ("LIMAP and hloc").

Conventions
-----------
* The image is ``camview.read_image(set_gray=False)``: LIMAP's ``CameraView.read_image`` decodes with
  ``cv2.imread`` (BGR) and resizes to the camera's ``(w, h)`` when set (``src/limap/base/camera_view.cc``);
  it is turned into RGB here. The segments are in the pixels of that image.
* Pixel convention: LIMAP projects and back-projects 2D points with COLMAP's intrinsics
  (``CameraView::projection`` = ``K (R X + T)``, ``camera_view.cc``), i.e. COLMAP's convention where the
  centre of the top-left pixel is (0.5, 0.5); ours puts it at (0, 0). So given segments are shifted by
  ``-pixel_offset`` (default :data:`LIMAP_PIXEL_OFFSET` = 0.5) on the way in. Pass ``pixel_offset=0`` for
  a detector whose output already counts pixel centres from 0. Matches are row indices, untouched by this.
* Segment scores: with a 5th column, ``score x sqrt(length)`` (the ranking score LIMAP's GlueStick
  wrapper computes from the same columns); with 4 columns, our default ``sqrt(length)``.
* Every given segment becomes one line of the wireframe, in order (``Frontend.extract(segments=...)``
  neither filters nor reorders); ``descinfo["line_index"]`` keeps the map anyway, and the matches are
  translated through it.

``descinfo`` keys (numpy arrays, saved with ``np.savez`` as LIMAP's ``limapio.save_npz`` does):

=========================  ==========  ========  ===========================================================
key                        shape       dtype     meaning
=========================  ==========  ========  ===========================================================
``image_shape``            [2]         int64     (H, W) of the image LIMAP gave (the GlueStick wrapper's key)
``num_segs``               scalar      int64     number of given segments (rows the matches index)
``junctions``              [N, 2]      float32   all nodes (junctions first) as the matcher sees them:
                                                 pixels of the processed image, our convention
``junc_scores``            [N]         float32   node scores
``junc_desc``              [D, N]      float32   node descriptors (the GlueStick wrapper's D x N layout)
``num_junctions``          scalar      int64     ``J``
``lines``                  [L, 2, 2]   float32   the segments as given (LIMAP's pixels)
``line_scores``            [L]         float32   the normalised line scores the matcher reads
``lines_junc_idx``         [L, 2]      int64     node index of each endpoint
``line_index``             [L]         int64     row of ``segs`` of each wireframe line
``matcher_image_size``     [2]         int64     (W, H) of the processed image (None-equivalent: [-1, -1]
                                                 for the official front-end, which gives the matcher none)
=========================  ==========  ========  ===========================================================
"""

from __future__ import annotations

import os
from typing import Any, Dict, Iterable, List, Mapping, NamedTuple, Optional, Union

import numpy as np
import torch

from .common import build_matcher, view_inputs

#: COLMAP's (and so LIMAP's) pixel convention minus ours: the centre of the top-left pixel is (0.5, 0.5)
LIMAP_PIXEL_OFFSET = 0.5

MODULE_NAME = "lightgluestick"

DESCINFO_KEYS = ("image_shape", "num_segs", "junctions", "junc_scores", "junc_desc", "num_junctions", "lines",
                 "line_scores", "lines_junc_idx", "line_index", "matcher_image_size")


class ExtractorOptions(NamedTuple):
    """The fields of LIMAP's ``BaseDetectorOptions`` (any object with these attributes works, LIMAP's own
    included). ``set_gray`` is ignored: the extractor reads the image in colour. ``weight_path`` is not
    used (our weights are found by name, see :mod:`lightgluestick.weights`)."""

    set_gray: bool = True
    max_num_2d_segs: int = 3000
    do_merge_lines: bool = False
    visualize: bool = False
    weight_path: Optional[str] = None


class MatcherOptions(NamedTuple):
    """The fields of LIMAP's ``BaseMatcherOptions``: ``topk`` (0: mutual matches of the matcher; k > 0: for
    each line of image 1 its k best lines of image 2 by ``raw_line_scores``), ``n_neighbors`` (only names the
    output folder), ``n_jobs`` (ignored: pairs are matched one after the other), ``weight_path`` (unused)."""

    topk: int = 10
    n_neighbors: int = 20
    n_jobs: int = 1
    weight_path: Optional[str] = None


def _segments(segs: Any) -> np.ndarray:
    arr = np.asarray(segs, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 5), np.float64)
    if arr.ndim != 2 or arr.shape[1] not in (4, 5):
        raise ValueError(f"segs must be [N, 4] or [N, 5] (x1, y1, x2, y2[, score]), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError("segs contain NaN or infinite values")
    return arr


def _to_rgb(img: Any) -> np.ndarray:
    arr = np.asarray(img)
    if arr.ndim == 3 and arr.shape[2] == 3:
        return np.ascontiguousarray(arr[..., ::-1])  # cv2.imread's BGR -> RGB
    if arr.ndim == 3 and arr.shape[2] == 4:
        return np.ascontiguousarray(arr[..., 2::-1])
    return arr


class LightGlueStickExtractor:
    """A LIMAP ``line2d`` extractor (the ``BaseDetector`` methods an extractor needs).

    Args:
        options: LIMAP's ``BaseDetectorOptions`` or :class:`ExtractorOptions`.
        device: None: CUDA when available.
        frontend: a ready :class:`~lightgluestick.frontend.Frontend` (else built from ``frontend_options``).
        pixel_offset: subtracted from the given segments' coordinates (module docstring).
        **frontend_options: :class:`~lightgluestick.frontend.FrontendConfig` fields (``features``,
            ``max_keypoints``, ``resize``, ...). ``max_lines`` does not apply: given segments are all used.
    """

    def __init__(self, options: Any = ExtractorOptions(), device: Optional[Union[str, torch.device]] = None,
                 frontend: Any = None, pixel_offset: float = LIMAP_PIXEL_OFFSET, **frontend_options: Any) -> None:
        from ..frontend import Frontend

        self.options = options
        self.set_gray = getattr(options, "set_gray", True)
        self.max_num_2d_segs = getattr(options, "max_num_2d_segs", 3000)
        self.weight_path = getattr(options, "weight_path", None)
        if not isinstance(pixel_offset, (int, float)) or isinstance(pixel_offset, bool) or not np.isfinite(pixel_offset):
            raise TypeError(f"pixel_offset must be a number, got {pixel_offset!r}")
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

    def extract(self, camview: Any, segs: Any) -> Dict[str, np.ndarray]:
        """The descinfo of ``segs`` ``[N, 5]`` (or ``[N, 4]``) in the image of ``camview`` (anything with
        LIMAP's ``read_image(set_gray)``)."""
        return self.compute_descinfo(_to_rgb(camview.read_image(set_gray=False)), segs)

    def compute_descinfo(self, image: Any, segs: Any) -> Dict[str, np.ndarray]:
        """The descinfo (module docstring) of ``segs`` in ``image`` (``[H, W]`` or ``[H, W, 3]`` RGB array,
        or anything :meth:`Frontend.extract` reads)."""
        arr = _segments(segs)
        seg = (arr[:, :4] - self.pixel_offset).reshape(-1, 2, 2).astype(np.float32)
        scores = None
        if arr.shape[1] == 5 and len(arr):
            scores = (arr[:, 4] * np.sqrt(np.linalg.norm(arr[:, 2:4] - arr[:, 0:2], axis=1))).astype(np.float32)
        fe = self.frontend
        full, (w, h) = fe.load(image)
        wf = fe.extract_loaded(full, (w, h), None, segments=seg, segment_scores=scores)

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
            "lines": arr[:, :4].reshape(-1, 2, 2).astype(np.float32),
            "line_scores": f32(wf.line_scores),
            "lines_junc_idx": wf.lines_junc_idx.detach().cpu().numpy().astype(np.int64),
            "line_index": wf.line_index.detach().cpu().numpy().astype(np.int64),
            "matcher_image_size": size,
        }

    def get_descinfo_folder(self, output_folder: str) -> str:
        return os.path.join(output_folder, "descinfos", self.get_module_name())

    def get_descinfo_fname(self, descinfo_folder: str, img_id: Any) -> str:
        return os.path.join(descinfo_folder, f"descinfo_{img_id}.npz")

    def save_descinfo(self, descinfo_folder: str, img_id: Any, descinfo: Mapping[str, Any]) -> None:
        os.makedirs(descinfo_folder, exist_ok=True)
        np.savez(self.get_descinfo_fname(descinfo_folder, img_id), **{k: np.asarray(v) for k, v in descinfo.items()})

    def read_descinfo(self, descinfo_folder: str, img_id: Any) -> Dict[str, np.ndarray]:
        fname = self.get_descinfo_fname(descinfo_folder, img_id)
        if not os.path.isfile(fname):
            raise FileNotFoundError(f"no descinfo for image {img_id!r}: '{fname}'")
        with np.load(fname, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    def extract_all_images(self, output_folder: str, imagecols: Any, all_2d_segs: Mapping[Any, Any],
                           skip_exists: bool = False) -> str:
        """LIMAP's ``BaseDetector.extract_all_images``: the descinfo of every image of ``imagecols``
        (``get_img_ids()``, ``camview(img_id)``) for ``all_2d_segs[img_id]``; returns the folder. Unlike
        LIMAP's, an existing folder is not emptied first (files are replaced one by one)."""
        from tqdm import tqdm

        folder = self.get_descinfo_folder(output_folder)
        os.makedirs(folder, exist_ok=True)
        for img_id in tqdm(list(imagecols.get_img_ids()), desc="lightgluestick descinfo"):
            if skip_exists and os.path.exists(self.get_descinfo_fname(folder, img_id)):
                continue
            self.save_descinfo(folder, img_id, self.extract(imagecols.camview(img_id), all_2d_segs[img_id]))
        return folder


def _check_descinfo(d: Mapping[str, Any], which: str) -> None:
    missing = [k for k in DESCINFO_KEYS if k not in d]
    if missing:
        raise ValueError(f"{which} is not a descinfo of {MODULE_NAME!r} (missing {missing}); extract it with "
                         f"LightGlueStickExtractor")


class LightGlueStickLineMatcher:
    """A LIMAP ``line2d`` matcher (the ``BaseMatcher`` methods LIMAP's runners call).

    Args:
        extractor: the :class:`LightGlueStickExtractor` whose descinfos are matched.
        options: LIMAP's ``BaseMatcherOptions`` or :class:`MatcherOptions` (``topk``, ``n_neighbors``, ...).
        device: None: the extractor's device.
        weights: matcher checkpoint (None: the default of the extractor's features).
        matcher: an already built LightGlueStick instead of ``weights``.
        depth_confidence, width_confidence, filter_threshold: matcher options (-1 off; None: the
            checkpoint's). Defaults: no early exit, no pruning (reproducible).
    """

    def __init__(self, extractor: Any, options: Any = MatcherOptions(), device: Optional[Union[str, torch.device]] = None,
                 weights: Any = None, matcher: Optional[torch.nn.Module] = None, depth_confidence: Optional[float] = -1.0,
                 width_confidence: Optional[float] = -1.0, filter_threshold: Optional[float] = None) -> None:
        self.extractor = extractor
        topk = getattr(options, "topk", 10)
        if isinstance(topk, bool) or not isinstance(topk, (int, np.integer)) or topk < 0:
            raise ValueError(f"options.topk must be an integer >= 0, got {topk!r}")
        self.topk = int(topk)
        self.n_neighbors = getattr(options, "n_neighbors", 20)
        self.n_jobs = getattr(options, "n_jobs", 1)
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

    def _inputs(self, d0: Mapping[str, Any], d1: Mapping[str, Any]) -> Dict[str, Any]:
        _check_descinfo(d0, "descinfo1")
        _check_descinfo(d1, "descinfo2")
        data: Dict[str, Any] = {}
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
        """Line matches ``[n, 2]`` int64: rows ``(i, j)`` = segment ``i`` of image 1, segment ``j`` of
        image 2 (rows of the ``segs`` given to :meth:`LightGlueStickExtractor.extract`).

        ``topk == 0``: the matcher's mutual matches (``line_matches0``), by ``i``. ``topk = k > 0``: for
        every line ``i`` of image 1, its ``min(k, L2)`` best lines of image 2 by ``raw_line_scores``, best
        first (``L1 * min(k, L2)`` rows, grouped by ``i``), as LIMAP's GlueStick matcher does."""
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

    def get_matches_folder(self, output_folder: str) -> str:
        return os.path.join(output_folder, f"{self.get_module_name()}_n{self.n_neighbors}_top{self.topk}")

    def read_descinfo(self, descinfo_folder: str, idx: Any) -> Dict[str, np.ndarray]:
        return self.extractor.read_descinfo(descinfo_folder, idx)

    def get_match_filename(self, matches_folder: str, idx: Any) -> str:
        return os.path.join(matches_folder, f"matches_{idx}.npy")

    def save_match(self, matches_folder: str, idx: Any, matches: Mapping[Any, np.ndarray]) -> None:
        """``{neighbour id: [n, 2] matches}`` as a 0-d object array in ``matches_<idx>.npy`` (LIMAP's
        ``limapio.save_npy`` format, read back with ``allow_pickle=True``)."""
        os.makedirs(matches_folder, exist_ok=True)
        with open(self.get_match_filename(matches_folder, idx), "wb") as f:
            np.save(f, np.array(dict(matches), dtype=object), allow_pickle=True)

    def read_match(self, matches_folder: str, idx: Any) -> Dict[Any, np.ndarray]:
        # our own files (save_match); pickle is needed for LIMAP's dict-in-npy format
        with open(self.get_match_filename(matches_folder, idx), "rb") as f:
            return np.load(f, allow_pickle=True).item()

    def _match_lists(self, output_folder: str, lists: Mapping[Any, Iterable[Any]], descinfo_folder: str,
                     skip_exists: bool) -> str:
        from tqdm import tqdm

        folder = self.get_matches_folder(output_folder)
        os.makedirs(folder, exist_ok=True)
        for img_id, others in tqdm(list(lists.items()), desc="lightgluestick line matches"):
            if skip_exists and os.path.exists(self.get_match_filename(folder, img_id)):
                continue
            d0 = self.read_descinfo(descinfo_folder, img_id)
            out: Dict[Any, np.ndarray] = {}
            for ng in others:
                if ng != img_id:
                    out[ng] = self.match_pair(d0, self.read_descinfo(descinfo_folder, ng))
            self.save_match(folder, img_id, out)
        return folder

    def match_all_neighbors(self, output_folder: str, image_ids: Iterable[Any], neighbors: Mapping[Any, List[Any]],
                            descinfo_folder: str, skip_exists: bool = False) -> str:
        """LIMAP's ``BaseMatcher.match_all_neighbors``: each image against its ``neighbors[img_id]``; one
        ``matches_<id>.npy`` per image; returns the folder (an existing one is not emptied first)."""
        return self._match_lists(output_folder, {i: neighbors[i] for i in image_ids}, descinfo_folder, skip_exists)

    def match_all_exhaustive_pairs(self, output_folder: str, image_ids: Iterable[Any], descinfo_folder: str,
                                   skip_exists: bool = False) -> str:
        """LIMAP's ``BaseMatcher.match_all_exhaustive_pairs``: each image against every other."""
        ids = list(image_ids)
        return self._match_lists(output_folder, {i: ids for i in ids}, descinfo_folder, skip_exists)


__all__ = ["LightGlueStickExtractor", "LightGlueStickLineMatcher", "ExtractorOptions", "MatcherOptions",
           "LIMAP_PIXEL_OFFSET", "MODULE_NAME", "DESCINFO_KEYS"]
