"""Line-segment detection (LSD) with one interface for OpenCV's LSD and pytlsd (layer: lines).

``method="opencv"`` (default): ``cv2.createLineSegmentDetector`` (Apache-2.0 since OpenCV 4.5.4);
``method="pytlsd"``: the official front-end's binding (optional, AGPL-3.0, imported only when asked for).
Both return :class:`lightgluestick.types.Lines` in the package convention (x, y pixels, centre of the
top-left pixel = (0, 0)), ranked by the official rule (docs/reference.md §5.1 "LSD"): length >=
``min_length``, score = precision x sqrt(length), the ``max_lines`` best first (stable sort, float32).

Coordinates, for the sub-sampling ``scale`` (0.8 by default): pytlsd's raw output is ours +
``0.5 / scale`` (it omits LSD's output shift, docs/reference.md §5.1), so we subtract it; OpenCV's is ours
- ``(0.5 / scale - 0.5)`` across the segment with reversed endpoints, so we add it and swap them. Raw
outputs thus differ by the single shift of docs/reference.md §5.1. ``official_coordinates=True`` returns
pytlsd's raw frame and ranks on it (bitwise the official selection). ``tests/lines/test_lines_lsd.py``
checks the conversions on a step edge.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from ..types import ImageSize, Lines

ImageLike = torch.Tensor | np.ndarray

METHODS = ("opencv", "pytlsd")

# OpenCV's LineSegmentDetectorModes (cv2.LSD_REFINE_NONE/STD/ADV), so that cv2 is imported lazily.
_REFINE = {"none": 0, "std": 1, "adv": 2}

#: OpenCV presets. ``"pytlsd_like"`` (the default) = pytlsd's parameters (docs/reference.md §5.1,
#: TLSD PYAPI.cpp): advanced refinement, density_th 0, log_eps 0; ``"opencv_default"`` =
#: ``cv2.createLineSegmentDetector()``'s defaults (REFINE_STD, density_th 0.7).
OPENCV_PRESETS: dict[str, dict[str, Any]] = {
    "pytlsd_like": dict(refine="adv", scale=0.8, sigma_scale=0.6, quant=2.0, ang_th=22.5, log_eps=0.0,
                        density_th=0.0, n_bins=1024),
    "opencv_default": dict(refine="std", scale=0.8, sigma_scale=0.6, quant=2.0, ang_th=22.5, log_eps=0.0,
                           density_th=0.7, n_bins=1024),
}
DEFAULT_OPENCV_PRESET = "pytlsd_like"

# pytlsd 0.0.2 ``lsd(img, scale, sigma_scale, density_th)`` defaults (TLSD src/PYAPI.cpp#L39-52).
PYTLSD_DEFAULTS: dict[str, Any] = dict(scale=0.8, sigma_scale=0.6, density_th=0.0)


# ---------------------------------------------------------------------------------------------- image handling
def to_gray_float(image: ImageLike) -> tuple[torch.Tensor, ImageSize, torch.device]:
    """``(gray [H, W] float32 in [0, 1] on CPU, (W, H), the device results go back to)`` of a checked image.

    Accepted: float tensor ``[H, W]``, ``[C, H, W]`` or ``[1, C, H, W]`` (C = 1 or 3, values in [0, 1]);
    numpy ``[H, W]``, ``[H, W, 1]`` or ``[H, W, 3]``, uint8 (divided by 255 in float64, then float32, as
    the official ``numpy_image_to_torch``) or float. RGB → gray = 0.299 R + 0.587 G + 0.114 B in float32
    (docs/reference.md §5.1 "Image input").
    """
    device = torch.device("cpu")
    if isinstance(image, torch.Tensor):
        device = image.device
        t = image.detach()
        if t.dtype == torch.uint8:
            raise TypeError("image tensor must be float in [0, 1], got uint8 (divide by 255, or pass a numpy array)")
        if not t.is_floating_point():
            raise TypeError(f"image tensor must be float in [0, 1], got dtype {t.dtype}")
        if t.ndim == 4:
            if t.shape[0] != 1:
                raise ValueError(f"image tensor must be one image [C, H, W]; got a batch of shape {tuple(t.shape)}")
            t = t[0]
        if t.ndim == 2:
            t = t[None]
        if t.ndim != 3 or t.shape[0] not in (1, 3):
            raise ValueError("image tensor must be [H, W] or [C, H, W] with C in (1, 3); "
                             f"got shape {tuple(image.shape)}")
        t = t.to("cpu", torch.float32)
    elif isinstance(image, np.ndarray):
        a = image
        if a.ndim == 3 and a.shape[2] in (1, 3):
            a = np.moveaxis(a, 2, 0)
        elif a.ndim == 2:
            a = a[None]
        else:
            raise ValueError(f"image array must be [H, W] or [H, W, 3]; got shape {image.shape}")
        if a.dtype == np.uint8:
            t = torch.from_numpy(np.ascontiguousarray(a) / 255.0).to(torch.float32)
        elif np.issubdtype(a.dtype, np.floating):
            t = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32).copy())
        else:
            raise TypeError(f"image array must be uint8 or float in [0, 1]; got dtype {image.dtype}")
    else:
        raise TypeError(f"image must be a torch.Tensor or a numpy array, got {type(image).__name__}")

    c, h, w = t.shape
    if h < 1 or w < 1:
        raise ValueError(f"image is empty (H, W) = ({h}, {w})")
    if not bool(torch.isfinite(t).all()):
        raise ValueError("image contains NaN or infinite values")
    lo, hi = float(t.min()), float(t.max())
    if lo < -1e-3 or hi > 1.0 + 1e-3:
        raise ValueError(f"float image values must lie in [0, 1]; got [{lo:.4g}, {hi:.4g}] "
                         "(pass uint8 for 0..255 data)")
    if c == 3:
        weights = t.new_tensor([0.299, 0.587, 0.114]).view(3, 1, 1)
        t = (t * weights).sum(0, keepdim=True)
    return t[0], (int(w), int(h)), device


def lsd_input_uint8(gray: torch.Tensor) -> np.ndarray:
    """The official LSD input, uint8 ``[H, W]`` (C-contiguous): ``np.uint8(gray * 255)`` of float32 ``gray``
    in [0, 1] (truncation, docs/reference.md §5.1)."""
    g = gray.clamp(0.0, 1.0).numpy()
    return np.ascontiguousarray(np.uint8(g * 255))


# ---------------------------------------------------------------------------------------------- ranking rule
def rank_segments(raw: np.ndarray, min_length: float, max_lines: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Official LSD filter (docs/reference.md §5.1; LGS ``lsd.py#L53-68``) on ``raw`` ``[n, 5]`` float32
    ``x1, y1, x2, y2, precision`` (the detector's coordinates): ``(order, scores)``, int64 rows of ``raw``
    (best first, stable for ties) and their float32 ``precision * sqrt(length)``."""
    raw = np.asarray(raw, dtype=np.float32)
    lengths = np.linalg.norm(raw[:, 2:4] - raw[:, 0:2], axis=1)  # float32, as the official filter
    keep = np.nonzero(lengths >= np.float32(min_length))[0]
    scores = raw[keep, 4] * np.sqrt(lengths[keep])
    order = np.argsort(-scores, kind="stable")
    if max_lines is not None:
        order = order[:max_lines]
    return keep[order].astype(np.int64), scores[order].astype(np.float32)


def clip_segments(segments: np.ndarray, image_size: ImageSize) -> tuple[np.ndarray, np.ndarray]:
    """Clip ``segments`` ``[n, 2, 2]`` (x, y, package convention) to the pixel centres ``[0, W - 1] x
    [0, H - 1]`` of ``image_size`` ``(W, H)`` along their own line (Liang-Barsky: the direction is kept;
    LSD's rectangles can reach a few pixels past the border). Returns ``(clipped [n, 2, 2] float32, valid
    [n] bool)``; ``valid`` is False for a segment entirely outside (its row is then meaningless); endpoints
    already inside are unchanged."""
    w, h = image_size
    p0, p1 = segments[:, 0].astype(np.float64), segments[:, 1].astype(np.float64)
    d = p1 - p0
    lo, hi = np.zeros(2), np.array([w - 1.0, h - 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (lo - p0) / d, (hi - p0) / d
    inside = (p0 >= lo) & (p0 <= hi)
    t_in = np.where(d != 0, np.minimum(ta, tb), np.where(inside, -np.inf, np.inf))
    t_out = np.where(d != 0, np.maximum(ta, tb), np.where(inside, np.inf, -np.inf))
    t0, t1 = np.maximum(0.0, t_in.max(axis=1)), np.minimum(1.0, t_out.min(axis=1))
    q0 = np.where((t0 > 0)[:, None], p0 + t0[:, None] * d, p0)
    q1 = np.where((t1 < 1)[:, None], p0 + t1[:, None] * d, p1)
    out = np.clip(np.stack([q0, q1], axis=1), lo, hi)  # rounding
    return out.astype(np.float32), t0 <= t1


# ---------------------------------------------------------------------------------------------- back-ends
def require_pytlsd():
    """The ``pytlsd`` module, or an ImportError whose message gives the install command."""
    try:
        import pytlsd  # noqa: PLC0415  (optional, AGPL inside: imported only on request)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "method='pytlsd' needs the optional package pytlsd (its LSD is AGPL-3.0): "
            "pip install 'lightgluestick[pytlsd]'; or use method='opencv'"
        ) from exc
    return pytlsd


def _check_number(name: str, value: Any, lo: float, hi: float, lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v) or v < lo or v > hi or (lo_open and v == lo):
        rng = f"({lo}, {hi}]" if lo_open else f"[{lo}, {hi}]"
        raise ValueError(f"{name} must be in {rng}, got {value}")
    return v


#: ``(name, lo, hi, lo_open)`` of the numeric detector parameters
_NUMBER_RANGES = (("scale", 0.0, 1.0, True), ("sigma_scale", 0.0, math.inf, True), ("density_th", 0.0, 1.0, False),
                  ("quant", 0.0, math.inf, False), ("ang_th", 0.0, 180.0, True), ("log_eps", -math.inf, math.inf, False))


class LineDetector:
    """Line-segment detector with the official ranking rule; ``LineDetector(...)(image) -> Lines``.

    Args:
        method: ``"opencv"`` (default) or ``"pytlsd"`` (optional extra).
        max_lines: keep the best ``max_lines`` segments (``None``: all). Official demo: 250.
        min_length: minimum segment length in pixels (inclusive). Official: 15.
        official_coordinates: coordinates in pytlsd's raw frame (package convention + 0.5 / scale); with
            pytlsd its exact outputs (bitwise parity with the official front-end), ranked on the raw
            segments as the official code does, nothing clipped.
        clip: (package convention only) :func:`clip_segments` before ranking, so every returned segment
            is inside the image and the length rule holds for it; segments entirely outside are dropped.
        preset: OpenCV only, ``"pytlsd_like"`` (default: REFINE_ADV, density_th 0, log_eps 0, like
            pytlsd) or ``"opencv_default"`` (``cv2.createLineSegmentDetector()``'s defaults).
        refine, scale, sigma_scale, quant, ang_th, log_eps, density_th, n_bins: OpenCV parameters
            overriding the preset (``refine`` in ``"none" | "std" | "adv"`` or 0/1/2).
        scale, sigma_scale, density_th: pytlsd parameters (pytlsd 0.0.2's ``lsd`` has no others).

    See the module docstring for the coordinate conversions and the tie rule.
    """

    def __init__(self, method: str = "opencv", max_lines: int | None = 250, min_length: float = 15.0,
                 official_coordinates: bool = False, clip: bool = True, **options: Any) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if max_lines is not None:
            if isinstance(max_lines, bool) or not isinstance(max_lines, (int, np.integer)):
                raise TypeError(f"max_lines must be an int or None, got {type(max_lines).__name__}")
            if max_lines < 0:
                raise ValueError(f"max_lines must be >= 0, got {max_lines}")
            max_lines = int(max_lines)
        self.method = method
        self.max_lines = max_lines
        self.min_length = _check_number("min_length", min_length, 0.0, float("inf"))
        self.official_coordinates = bool(official_coordinates)
        self.clip = bool(clip)
        self.preset = options.pop("preset", DEFAULT_OPENCV_PRESET) if method == "opencv" else None
        if method == "opencv" and self.preset not in OPENCV_PRESETS:
            raise ValueError(f"preset must be one of {tuple(OPENCV_PRESETS)}, got {self.preset!r}")
        params = dict(OPENCV_PRESETS[self.preset] if method == "opencv" else PYTLSD_DEFAULTS)
        unknown = set(options) - set(params)
        if unknown:
            what, also = ("OpenCV LSD", " and 'preset'") if method == "opencv" else ("pytlsd", "")
            raise TypeError(f"unknown {what} option(s) {sorted(unknown)}; known: {sorted(params)}{also}")
        params.update(options)
        if method == "opencv":
            refine = params["refine"]
            refine = _REFINE.get(refine.lower(), refine) if isinstance(refine, str) else refine
            if isinstance(refine, (bool, str)) or refine not in (0, 1, 2):
                raise ValueError(f"refine must be one of {tuple(_REFINE)} or 0/1/2, got {params['refine']!r}")
            params["refine"] = int(refine)
        else:
            require_pytlsd()  # fail early, with the install hint
        for name, lo, hi, lo_open in _NUMBER_RANGES:
            if name in params:
                params[name] = _check_number(name, params[name], lo, hi, lo_open)
        if method == "opencv":
            nb = params["n_bins"]
            if isinstance(nb, bool) or not isinstance(nb, (int, np.integer)) or nb < 1:
                raise ValueError(f"n_bins must be a positive int, got {nb!r}")
            params["n_bins"] = int(nb)
        self.params = params
        # one cv2.LineSegmentDetector per thread: the OpenCV object keeps per-call state and is not
        # safe to share (two threads on one detector corrupted the heap or returned wrong segments)
        self._local = threading.local()

    def __getstate__(self) -> dict[str, Any]:  # picklable (worker processes): the OpenCV objects stay behind
        state = dict(self.__dict__)
        state.pop("_local", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    def __repr__(self) -> str:
        return (f"LineDetector(method={self.method!r}, max_lines={self.max_lines}, min_length={self.min_length}, "
                f"official_coordinates={self.official_coordinates}, params={self.params})")

    # raw detections --------------------------------------------------------------------------
    def detect_raw(self, image: ImageLike) -> np.ndarray:
        """The detector's raw output ``[n, 5]`` float32 ``x1, y1, x2, y2, precision``, in its own
        coordinates and endpoint order (no conversion, no filtering). Takes the same inputs as
        :meth:`__call__`."""
        gray, _, _ = to_gray_float(image)
        return self._raw_from_uint8(lsd_input_uint8(gray))

    def _raw_from_uint8(self, img: np.ndarray) -> np.ndarray:
        p = self.params
        if self.method == "pytlsd":
            out = require_pytlsd().lsd(img, scale=p["scale"], sigma_scale=p["sigma_scale"], density_th=p["density_th"])
            return np.asarray(out, dtype=np.float32).reshape(-1, 5)
        detector = getattr(self._local, "cv_detector", None)
        if detector is None:
            import cv2  # noqa: PLC0415  (lazy: keeps `import lightgluestick` cheap)

            detector = self._local.cv_detector = cv2.createLineSegmentDetector(
                p["refine"], p["scale"], p["sigma_scale"], p["quant"], p["ang_th"], p["log_eps"],
                p["density_th"], p["n_bins"],
            )
        lines, _width, prec, _nfa = detector.detect(img)
        if lines is None:
            return np.zeros((0, 5), np.float32)
        lines = np.asarray(lines, dtype=np.float32).reshape(-1, 4)
        if prec is None:  # LSD_REFINE_NONE/STD builds may not return it: the constant ang_th / 180
            prec = np.full(len(lines), p["ang_th"] / 180.0)
        prec = np.asarray(prec, dtype=np.float32).reshape(-1, 1)
        return np.concatenate([lines, prec], axis=1)

    # conversion -------------------------------------------------------------------------------
    def _to_package(self, raw4: np.ndarray) -> np.ndarray:
        """``[k, 4]`` raw float32 → ``[k, 2, 2]`` float32 in the requested convention."""
        s = self.params["scale"]
        segs = raw4.reshape(-1, 2, 2)
        if self.method == "pytlsd":
            if self.official_coordinates:
                return segs.copy()
            return segs - np.float32(0.5 / s)
        segs = segs[:, ::-1]  # OpenCV's direction is reversed w.r.t. pytlsd's
        shift = 0.5 / s - 0.5  # → package convention
        if self.official_coordinates:
            shift += 0.5 / s  # → pytlsd's raw frame
        return np.ascontiguousarray(segs + np.float32(shift))

    def __call__(self, image: ImageLike) -> Lines:
        """Detect, rank and convert ``image`` (see :func:`to_gray_float`): :class:`Lines`, ``segments``
        ``[L, 2, 2]`` float32 (x, y), ``scores`` ``[L]`` float32 descending, ``image_size`` (W, H), on the
        input tensor's device (CPU for numpy input)."""
        gray, size, device = to_gray_float(image)
        raw = self._raw_from_uint8(lsd_input_uint8(gray))
        if self.official_coordinates:
            order, scores = rank_segments(raw, self.min_length, self.max_lines)
            segs = self._to_package(raw[order, :4])
        else:
            segs = self._to_package(raw[:, :4])
            if self.clip:
                segs, valid = clip_segments(segs, size)
                segs, raw = segs[valid], raw[valid]
            cand = np.concatenate([segs.reshape(-1, 4), raw[:, 4:5]], axis=1)
            order, scores = rank_segments(cand, self.min_length, self.max_lines)
            segs = segs[order]
        return Lines(
            segments=torch.from_numpy(np.ascontiguousarray(segs, dtype=np.float32)).to(device),
            scores=torch.from_numpy(scores).to(device),
            image_size=size,
        )


def detect_lines(image: ImageLike, method: str = "opencv", max_lines: int | None = 250, min_length: float = 15.0,
                 **options: Any) -> Lines:
    """``LineDetector(method, max_lines, min_length, **options)(image)``: :class:`Lines` of ``image`` (as
    :func:`to_gray_float` takes it); ``method`` ``"opencv"`` (default, permissive) or ``"pytlsd"`` (optional,
    official parity)."""
    return LineDetector(method=method, max_lines=max_lines, min_length=min_length, **options)(image)


def lines_from_segments(segments: torch.Tensor | np.ndarray | Sequence,
                        scores: torch.Tensor | np.ndarray | Sequence | None = None,
                        image_size: ImageSize | None = None) -> Lines:
    """Wrap user-given segments as :class:`Lines` (no reordering: row ``l`` stays row ``l``).

    Args:
        segments: ``[N, 2, 2]`` (or ``[N, 4]``) (x, y) pixels, package convention; tensor, array or sequence.
        scores: ``[N]`` (higher = better). Default: ``sqrt(length)`` (the LSD rule, constant precision).
        image_size: ``(W, H)``; when given, every endpoint must lie inside the image extent
            ``[-0.5, W - 0.5] x [-0.5, H - 0.5]`` (with 0.5 px slack).

    Returns:
        :class:`Lines` (copies; float dtype and device follow ``segments``, integers become float32).
    """
    seg = segments
    if not isinstance(seg, torch.Tensor):
        try:
            seg = torch.as_tensor(np.asarray(seg))
        except (TypeError, ValueError) as exc:
            raise TypeError(f"segments must be a tensor or an array of numbers: {exc}") from exc
    seg = seg.detach().clone()
    if seg.dtype == torch.bool or seg.is_complex():
        raise TypeError(f"segments must be real numbers, got dtype {seg.dtype}")
    if not seg.is_floating_point():
        seg = seg.to(torch.float32)
    if seg.ndim == 2 and seg.shape[1] == 4:
        seg = seg.reshape(-1, 2, 2)
    if seg.ndim == 1 and seg.numel() == 0:
        seg = seg.reshape(0, 2, 2)
    if seg.ndim != 3 or tuple(seg.shape[1:]) != (2, 2):
        raise ValueError(f"segments must have shape [N, 2, 2] (or [N, 4]); got {tuple(seg.shape)}")
    if not bool(torch.isfinite(seg).all()):
        raise ValueError("segments contain NaN or infinite values")
    n = seg.shape[0]
    if scores is None:
        sc = torch.linalg.norm(seg[:, 1] - seg[:, 0], dim=-1).sqrt()
    else:
        sc = scores if isinstance(scores, torch.Tensor) else torch.as_tensor(np.asarray(scores))
        sc = sc.detach().clone()
        if sc.dtype == torch.bool or not (sc.is_floating_point() or sc.dtype in
                                          (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8)):
            raise TypeError(f"scores must be real numbers, got dtype {sc.dtype}")
        sc = sc.to(device=seg.device, dtype=seg.dtype)
        if tuple(sc.shape) != (n,):
            raise ValueError(f"scores must have shape [{n}] to match the segments; got {tuple(sc.shape)}")
        if not bool(torch.isfinite(sc).all()):
            raise ValueError("scores contain NaN or infinite values")
    if image_size is not None:
        if (not isinstance(image_size, (tuple, list)) or len(image_size) != 2
                or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in image_size)):
            raise ValueError(f"image_size must be (W, H) with positive ints, got {image_size!r}")
        image_size = (int(image_size[0]), int(image_size[1]))
        if n:
            w, h = image_size
            x, y = seg[..., 0], seg[..., 1]
            if bool((x < -1.0).any() | (x > w).any() | (y < -1.0).any() | (y > h).any()):
                raise ValueError(f"segments fall outside the image of size (W, H) = {image_size} "
                                 "(are x and y swapped, or is image_size (H, W)?)")
    return Lines(segments=seg, scores=sc, image_size=image_size)
