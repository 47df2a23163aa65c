"""The matching page (layer 6): ``lightgluestick web`` serves a local Gradio page (the ``web`` extra, imported
only when a page is built) to match two images (upload, paste or the example pair) with the ``Pipeline``
options users turn most; out come the CLI's pictures, counts, stage times and JSON. Safe on a workstation:
127.0.0.1, no public link, no analytics, one match at a time behind a bounded queue, uploads decoded through
the CLI's guard (:func:`lightgluestick.io.load_image`), refusals in words (never a traceback or a server
path), one temporary folder removed when the server stops.
"""

from __future__ import annotations

import argparse
import dataclasses
import html
import inspect
import os
import re
import shutil
import socket
import sys
import tempfile
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import io as image_io
from . import options
from .argtypes import confidence_arg, limit_arg
from .frontend import FEATURES, FrontendConfig
from .paths import DEMO_PAIR

#: what to install for the page
WEB_EXTRA = 'pip install "lightgluestick[web]"'
DEFAULT_HOST = "127.0.0.1"
#: matches waiting behind the running one; one more request is told that the queue is full
DEFAULT_QUEUE_SIZE = 8
#: largest upload in bytes (Gradio refuses a larger file before it is stored)
MAX_UPLOAD_BYTES = 100 * 1024 * 1024
#: how many pipelines (one per set of model options) stay loaded
PIPELINE_CACHE_SIZE = 3
#: longer side of the previews of the inputs, px
PREVIEW_SIDE = 768
#: the seed of the RANSAC, the one ``lightgluestick match`` uses
RANSAC_SEED = 0

#: the two inputs, as the page names them
IMAGE_NAMES = ("image 1", "image 2")


def require_gradio():
    """The ``gradio`` module, or an ImportError that names the extra to install."""
    try:
        import gradio
    except ImportError:
        raise ImportError(f"'lightgluestick web' needs Gradio, the web extra: {WEB_EXTRA}") from None
    return gradio


def _match_takes(name: str) -> bool:
    """Whether :meth:`Pipeline.match` takes the keyword ``name`` (options the page shows when it does)."""
    from .pipeline import Pipeline

    return name in inspect.signature(Pipeline.match).parameters


# --------------------------------------------------------------------------- options

@dataclass(frozen=True)
class MatchOptions:
    """The options of the page, with the defaults of ``Pipeline()`` and ``lightgluestick match``.

    Attributes:
        features: point features, one of :data:`lightgluestick.frontend.FEATURES`.
        max_keypoints, max_lines: per image; ``None`` no limit, ``0`` none, ``N`` the strongest N.
        resize: longer side at most this many px (``None``: full size).
        filter_threshold, depth_confidence, width_confidence: matcher options; ``None`` the checkpoint's
            (what ``Pipeline()`` uses); -1 turns early exit / pruning off.
        ransac, ransac_threshold: fit a point + line homography and show its inliers (threshold: px of image 2).
        rotations: the rotation search of :meth:`Pipeline.match` (``None``: off), where it takes one."""

    features: str = FrontendConfig.features
    max_keypoints: int | None = FrontendConfig.max_keypoints
    max_lines: int | None = FrontendConfig.max_lines
    resize: int | None = FrontendConfig.resize
    filter_threshold: float | None = None
    depth_confidence: float | None = None
    width_confidence: float | None = None
    ransac: bool = True
    ransac_threshold: float = 2.0
    rotations: int | None = None

    def validate(self) -> MatchOptions:
        """This object, or a ValueError naming the first option out of range."""
        if self.features not in FEATURES:
            raise ValueError(f"features must be one of {', '.join(FEATURES)}, got {self.features!r}")
        for name in ("max_keypoints", "max_lines"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise ValueError(f"{name} must be None (no limit), 0 (none) or a positive count, got {v!r}")
        if self.resize is not None and (isinstance(self.resize, bool) or not isinstance(self.resize, int)
                                        or self.resize < 1):
            raise ValueError(f"resize must be None (full size) or a positive number of px, got {self.resize!r}")
        if self.filter_threshold is not None and not 0 <= self.filter_threshold < 1:
            raise ValueError(f"filter threshold must be in [0, 1), got {self.filter_threshold}")
        for name in ("depth_confidence", "width_confidence"):
            v = getattr(self, name)
            if v is not None and not (v == -1 or 0 < v <= 1):
                raise ValueError(f"{name.replace('_', ' ')} must be -1 (off) or in (0, 1], got {v}")
        if not self.ransac_threshold > 0:
            raise ValueError(f"RANSAC threshold must be > 0 px, got {self.ransac_threshold}")
        if self.rotations is not None and (not isinstance(self.rotations, int) or self.rotations < 1):
            raise ValueError(f"rotations must be None (off) or a positive count, got {self.rotations!r}")
        return self

    def model_key(self) -> tuple:
        """The options that need their own :class:`Pipeline` (the others apply to a built one)."""
        return (self.features, self.max_keypoints, self.max_lines, self.resize, self.filter_threshold,
                self.depth_confidence, self.width_confidence)


def default_options() -> MatchOptions:
    """:class:`MatchOptions` with the defaults of ``Pipeline()`` and of ``lightgluestick match`` (its RANSAC
    threshold is :func:`lightgluestick.geometry.estimate_homography`'s default)."""
    from .geometry import estimate_homography

    return MatchOptions(ransac_threshold=float(inspect.signature(estimate_homography).parameters["threshold"].default))


def _limit_from_page(value: Any, name: str) -> int | None:
    """A page count (-1 no limit, 0 none, N) as a front-end option (None, 0, N); ValueError when malformed."""
    try:
        return limit_arg(name)(str(int(value)) if float(value) == int(value) else str(value))
    except (argparse.ArgumentTypeError, TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be -1 (no limit), 0 (none) or a positive whole number, got {value!r}") from None


def _resize_from_page(value: Any) -> int | None:
    """The page's resize (0 full size, N px) as the front-end option (None, N); ValueError when malformed."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = -1.0
    if v < 0 or v != int(v):
        raise ValueError(f"resize must be 0 (full size) or a whole number of px, got {value!r}")
    return int(v) or None


def _confidence_from_page(value: Any, name: str) -> float:
    try:
        return confidence_arg(name)(str(float(value)))
    except (argparse.ArgumentTypeError, TypeError, ValueError):
        raise ValueError(f"{name} must be -1 (off) or in (0, 1], got {value!r}") from None


# --------------------------------------------------------------------------- inputs

@dataclass(frozen=True)
class Picture:
    """One input of the page: ``path`` on the server (an upload or a shipped example), ``name`` the user
    knows (never a server path), ``size`` ``(W, H)`` px, ``preview`` a small PNG (EXIF orientation applied)."""

    path: str
    name: str
    size: tuple[int, int]
    preview: str


class UploadError(ValueError):
    """An input the page refuses; the message, for the user, says which image and what is wrong."""


class ModelError(ValueError):
    """Options no pipeline can be built for (e.g. features without weights); the message is for the user."""


def _without_paths(text: str) -> str:
    """``text`` with quoted absolute paths (of the server) replaced by their file names."""
    return re.sub(r"'(?:/|[A-Za-z]:\\\\)[^']*'", lambda m: "'" + os.path.basename(m.group(0)[1:-1]) + "'", text)


def explain_image_error(exc: BaseException, path: str, name: str, which: str) -> str:
    """The page's message for ``exc`` of :func:`lightgluestick.io.load_image` on ``path`` (the user's ``name``):
    which image, what is wrong in plain words, and the guard's detail without the server path."""
    detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    for spelled in (f"'{path}'", path, os.path.basename(path)):
        detail = detail.replace(spelled, f"'{name}'" if spelled.startswith("'") else name)
    low = detail.lower()
    if "cannot decode" in low or "unsupported dtype" in low or "channels" in low:
        what = "not an image (or a format this page cannot read: use PNG, JPEG, TIFF, BMP or WebP)"
    elif "decoding limit" in low or "decompression-bomb" in low or "max_pixels" in low:
        what = "too large"
    elif "too small" in low:
        what = f"too small (both sides must be at least {image_io.MIN_SIDE} px)"
    elif "empty" in low:
        what = "an empty file"
    else:
        what = "not usable"
    detail = detail.replace("max_pixels=None", "a larger limit")
    return f"{which.capitalize()} ('{name}') is {what}: {detail}"


def read_picture(path: str, name: str, which: str, work_dir: Path) -> Picture:
    """The :class:`Picture` of ``path`` (the user's ``name``; ``which``: ``"image 1"`` or ``"image 2"``) through
    the CLI's guard (:func:`lightgluestick.io.load_image`), its preview in ``work_dir``; UploadError if refused."""
    import cv2
    import numpy as np

    try:
        tensor, size = image_io.load_image(path, max_pixels=image_io.MAX_DECODE_PIXELS)
    except (ValueError, TypeError) as exc:
        raise UploadError(explain_image_error(exc, str(path), name, which)) from None
    small, _ = image_io.resize_image(tensor, PREVIEW_SIDE)
    pic = (small.clamp(0, 1) * 255).round().byte().numpy()
    pic = pic[0] if pic.shape[0] == 1 else cv2.cvtColor(np.ascontiguousarray(pic.transpose(1, 2, 0)), cv2.COLOR_RGB2BGR)
    preview = work_dir / "previews" / f"{uuid.uuid4().hex}.png"
    preview.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(preview), pic):
        raise OSError(f"cannot write the preview of {which}")
    return Picture(path=str(path), name=name, size=size, preview=str(preview))


# --------------------------------------------------------------------------- matching

class Matcher:
    """The pipelines of the page, built once per set of model options, shared by every visitor, on ``device``
    (None: CUDA when available); ``cache_size`` stay loaded (the least recently used one is dropped)."""

    def __init__(self, device: str | None = None, cache_size: int = PIPELINE_CACHE_SIZE):
        if cache_size < 1:
            raise ValueError(f"cache_size must be >= 1, got {cache_size}")
        self.device = device
        self.cache_size = cache_size
        self._pipes: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def pipeline(self, options: MatchOptions):
        """The :class:`Pipeline` of ``options`` (built on first use: the same as ``Pipeline(**those options)``)."""
        from .pipeline import Pipeline

        key = options.model_key()
        with self._lock:
            if key in self._pipes:
                self._pipes.move_to_end(key)
                return self._pipes[key]
            kwargs = dict(features=options.features, max_keypoints=options.max_keypoints,
                          max_lines=options.max_lines, resize=options.resize, filter_threshold=options.filter_threshold,
                          depth_confidence=options.depth_confidence, width_confidence=options.width_confidence)
            if self.device is not None:
                kwargs["device"] = self.device
            try:
                pipe = Pipeline(**kwargs)
            except (ValueError, TypeError, ImportError, FileNotFoundError) as exc:
                msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise ModelError(f"no matcher for features={options.features!r}: {_without_paths(msg)}") from None
            self._pipes[key] = pipe
            while len(self._pipes) > self.cache_size:
                self._pipes.popitem(last=False)
            return pipe

    def checkpoint_values(self, options: MatchOptions) -> dict[str, float]:
        """The matcher options the checkpoint of ``options``' pipeline stores (what ``None`` means)."""
        conf = getattr(self.pipeline(options).matcher, "conf", None)
        return {k: float(getattr(conf, k)) for k in ("filter_threshold", "depth_confidence", "width_confidence")
                if conf is not None and getattr(conf, k, None) is not None}

    def match(self, pic0: Picture, pic1: Picture, options: MatchOptions, out_dir: Path, progress=None) -> dict[str, Any]:
        """Match two :func:`read_picture` inputs with ``options`` (validated here), pictures and JSON written into
        ``out_dir``; ``progress``: ``progress(fraction, desc)`` or None. Returns ``{"result": MatchResult,
        "counts", "timings_ms", "plots": {name: png path}, "json": path}``; ``counts``: ``keypoints0/1``,
        ``lines0/1``, ``point_matches``, ``line_matches``, ``point_inliers``, ``line_inliers`` (None without
        RANSAC), ``homography``. UploadError: an input the pipeline's checks refuse."""
        options.validate()
        step = progress or (lambda *a, **k: None)
        step(0.05, desc="loading the matcher")
        pipe = self.pipeline(options)
        step(0.2, desc="detecting and matching")
        extra = {"rotations": options.rotations} if options.rotations is not None and _match_takes("rotations") else {}
        try:
            result = pipe.match(pic0.path, pic1.path, **extra)
        except (ValueError, TypeError) as exc:
            bad = next(((p, w) for p, w in zip((pic0, pic1), IMAGE_NAMES, strict=True) if p.path in str(exc)), None)
            if bad is None:
                raise
            raise UploadError(explain_image_error(exc, bad[0].path, bad[0].name, bad[1])) from None
        # the JSON names the images by the names the user gave them, never by a server path
        result = dataclasses.replace(result, sources=(pic0.name, pic1.name))
        info = None
        if options.ransac:
            step(0.7, desc="RANSAC")
            if len(result.point_matches) + len(result.line_matches) >= 4:
                info = result.estimate_homography(threshold=options.ransac_threshold, seed=RANSAC_SEED)[1]
            else:
                info = {"success": False, "reason": "fewer than 4 matches", "point_inliers": None, "line_inliers": None}
        step(0.8, desc="drawing")
        out_dir.mkdir(parents=True, exist_ok=True)
        plots = result.plot(out_dir, inliers=info)
        json_path = out_dir / f"{Path(pic0.name).stem}_{Path(pic1.name).stem}_matches.json"
        json_path.write_text(result.to_json())

        def inliers(key):
            flags = None if info is None else info.get(key)
            return None if info is None else 0 if flags is None else int(sum(bool(f) for f in list(flags)))

        counts = {
            "keypoints0": len(result.keypoints0), "keypoints1": len(result.keypoints1),
            "lines0": len(result.lines0), "lines1": len(result.lines1),
            "point_matches": len(result.point_matches), "line_matches": len(result.line_matches),
            "point_inliers": inliers("point_inliers"), "line_inliers": inliers("line_inliers"),
            "homography": None if info is None else ("found" if info.get("success") else
                                                    f"none ({info.get('reason') or 'failed'})"),
        }
        step(1.0, desc="done")
        return {"result": result, "counts": counts, "timings_ms": dict(result.timings_ms), "plots": plots,
                "json": str(json_path)}


def counts_html(counts: dict[str, Any]) -> str:
    """The counts as a small table; every value cell carries ``data-key`` (read by the browser test)."""
    rows = [("keypoints", "keypoints0", "keypoints1"), ("line segments", "lines0", "lines1"),
            ("point matches", "point_matches", None), ("line matches", "line_matches", None),
            ("RANSAC point inliers", "point_inliers", None), ("RANSAC line inliers", "line_inliers", None),
            ("homography", "homography", None)]
    out = ['<table class="lgs-table"><tr><th></th><th>image 1</th><th>image 2</th></tr>']
    for label, k0, k1 in rows:
        def cell(k, span=1):
            v = counts.get(k)
            shown = "off" if v is None else html.escape(str(v))
            return f'<td data-key="{k}" colspan="{span}">{shown}</td>'

        out.append(f"<tr><th>{label}</th>{cell(k0) + cell(k1) if k1 else cell(k0, 2)}</tr>")
    out.append("</table>")
    return "".join(out)


def timings_html(timings_ms: dict[str, float]) -> str:
    """The time of each stage (:attr:`MatchResult.timings_ms`) as a small table."""
    cells = "".join(f'<tr><th>{html.escape(k)}</th><td data-key="{html.escape(k)}">{v:.0f} ms</td></tr>'
                    for k, v in timings_ms.items())
    return f'<table class="lgs-table">{cells}</table>'


# --------------------------------------------------------------------------- the page

_CSS = """
.lgs-table { border-collapse: collapse; font-size: 0.9em; }
.lgs-table th, .lgs-table td { padding: 2px 10px; text-align: left; }
#lgs-status p { margin: 0; }
"""
#: the buttons of the result pictures (no "share": it posts to Hugging Face)
_BUTTONS = ["download", "fullscreen"]


def _take_upload(file_value, which: str, work_dir: Path):
    """An upload of gr.File -> (Picture or None, preview, status)."""
    if file_value is None:
        return None, None, ""
    path = file_value if isinstance(file_value, str) else getattr(file_value, "name", str(file_value))
    name = os.path.basename(path)
    try:
        pic = read_picture(path, name, which, work_dir)
    except UploadError as exc:
        return None, None, f"**Refused:** {exc}"
    except Exception as exc:  # noqa: BLE001 - the page shows words, the log the details
        _log_failure(exc)
        return None, None, f"**Refused:** {which} could not be read ({type(exc).__name__})."
    return pic, pic.preview, f"{which.capitalize()}: '{name}', {pic.size[0]} x {pic.size[1]} px."


def _take_paste(value, which: str, work_dir: Path):
    """A paste into the preview (a file Gradio stored) -> the same as an upload."""
    if value is None:
        return None, None, ""
    pic, preview, status = _take_upload(value, which, work_dir)
    if pic is not None:
        pic = dataclasses.replace(pic, name=f"pasted_{which.replace(' ', '')}.png")
        status = f"{which.capitalize()}: pasted, {pic.size[0]} x {pic.size[1]} px."
    return pic, preview, status


def _page_options(stored: dict[str, float], features, max_kp, max_lines, resize, thr, depth, width, ransac,
                  ransac_thr, *more) -> MatchOptions:
    """The page's option values as validated :class:`MatchOptions` (a checkpoint value as ``None``)."""
    return MatchOptions(
        features=str(features),
        max_keypoints=_limit_from_page(max_kp, "max keypoints"),
        max_lines=_limit_from_page(max_lines, "max lines"),
        resize=_resize_from_page(resize),
        filter_threshold=None if _same(thr, stored.get("filter_threshold")) else float(thr),
        **{f"{k}_confidence": None if _same(v, stored.get(f"{k}_confidence")) else
           _confidence_from_page(v, f"{k} confidence") for k, v in (("depth", depth), ("width", width))},
        ransac=bool(ransac), ransac_threshold=float(ransac_thr), rotations=int(more[0]) if more and more[0] else None,
    ).validate()


def _input_panel(gr):
    """The two previews (paste here) and uploads, and the status line: ``(previews, uploads, example, match,
    status)``."""
    previews, uploads = [], []
    with gr.Row():
        for i, which in enumerate(IMAGE_NAMES):
            with gr.Column():
                previews.append(gr.Image(label=f"{which.capitalize()} (paste here)", type="filepath",
                                         sources=["clipboard"], interactive=True, height=280, buttons=["fullscreen"],
                                         elem_id=f"lgs-preview{i}"))
                uploads.append(gr.File(label=f"Upload {which}", file_count="single", type="filepath",
                                       elem_id=f"lgs-upload{i}"))
    with gr.Row():
        example_button = gr.Button("Load the example pair", elem_id="lgs-example")
        match_button = gr.Button("Match", variant="primary", elem_id="lgs-match")
    return previews, uploads, example_button, match_button, gr.Markdown("", elem_id="lgs-status")


def _options_panel(gr, d: MatchOptions, stored: dict[str, float]) -> list:
    """The option inputs, in the order of :func:`_page_options` (the rotation search where it exists)."""
    def shown(v, key, off=-1.0):
        return float(v) if v is not None else stored.get(key, off)

    with gr.Accordion("Options (the defaults are Pipeline()'s)", open=True):
        with gr.Row():
            inputs = [
                gr.Dropdown(list(FEATURES), value=d.features, label="features", elem_id="lgs-features"),
                gr.Number(value=-1 if d.max_keypoints is None else d.max_keypoints, precision=0,
                          label="max keypoints (-1 no limit, 0 none)", elem_id="lgs-max-keypoints"),
                gr.Number(value=-1 if d.max_lines is None else d.max_lines, precision=0,
                          label="max lines (-1 no limit, 0 none)", elem_id="lgs-max-lines"),
                gr.Number(value=d.resize or 0, precision=0, label="resize: longer side in px (0 full size)",
                          elem_id="lgs-resize")]
        with gr.Row():
            inputs += [
                gr.Slider(0.0, 0.99, value=shown(d.filter_threshold, "filter_threshold", 0.1), step=0.01,
                          label="filter threshold (match score)", elem_id="lgs-filter-threshold"),
                gr.Number(value=shown(d.depth_confidence, "depth_confidence"),
                          label="depth confidence (early exit; -1 off)", elem_id="lgs-depth"),
                gr.Number(value=shown(d.width_confidence, "width_confidence"),
                          label="width confidence (point pruning; -1 off)", elem_id="lgs-width")]
        with gr.Row():
            inputs += [gr.Checkbox(value=d.ransac, label="RANSAC homography (inliers)", elem_id="lgs-ransac"),
                       gr.Number(value=d.ransac_threshold, label="RANSAC threshold (px)",
                                 elem_id="lgs-ransac-threshold")]
        if _match_takes("rotations"):  # only where Pipeline.match takes it
            inputs.append(gr.Number(value=0, precision=0, label="rotation search (0 off)", elem_id="lgs-rotations"))
    return inputs


def _result_panel(gr) -> list:
    """The outputs of a match, in the order ``run`` returns them (the status line last, added by the caller)."""
    with gr.Row():
        counts = gr.HTML("", label="counts", elem_id="lgs-counts")
        timings = gr.HTML("", label="time per stage", elem_id="lgs-timings")
        download = gr.DownloadButton("Download the matches (.json)", value=None, interactive=False,
                                     elem_id="lgs-download")
    plots = [gr.Image(label=label, type="filepath", interactive=False, buttons=_BUTTONS, elem_id=elem_id)
             for label, elem_id in (("point matches", "lgs-point-matches"), ("line matches", "lgs-line-matches"),
                                    ("RANSAC inliers (green) and outliers (red)", "lgs-inliers"))]
    return [*plots, counts, timings, download]


def build_page(matcher: Matcher, work_dir: Path, queue_size: int = DEFAULT_QUEUE_SIZE):
    """The Gradio page, a ``gr.Blocks`` (not launched) on the shared pipelines of ``matcher``, queued: one
    match at a time, at most ``queue_size`` waiting (one more is told the page is busy). ``work_dir``: the
    temporary folder of previews and results (Gradio's uploads go there too: see :func:`start`)."""
    if queue_size < 1:
        raise ValueError(f"queue_size must be >= 1, got {queue_size}")
    gr = require_gradio()
    stored = matcher.checkpoint_values(default_options())  # the default checkpoint's: what Pipeline() runs with

    def example():
        pics = [read_picture(str(p), p.name, w, work_dir) for p, w in zip(DEMO_PAIR, IMAGE_NAMES, strict=True)]
        return (pics[0], pics[0].preview, pics[1], pics[1].preview, None, None,
                f"The example pair: '{DEMO_PAIR[0].name}' and '{DEMO_PAIR[1].name}'.")

    def run(pic0, pic1, *values, progress=gr.Progress()):  # noqa: B008 - how Gradio asks for a progress bar
        empty = (None, None, None, "", "", gr.update(value=None, interactive=False))
        missing = [w for p, w in zip((pic0, pic1), IMAGE_NAMES, strict=True) if p is None]
        if missing:
            return (*empty, f"**Cannot match:** add {' and '.join(missing)} first (upload, paste, or the example pair).")
        try:
            opts = _page_options(stored, *values)
        except (ValueError, TypeError) as exc:
            return (*empty, f"**Cannot match:** {exc}.")
        try:
            done = matcher.match(pic0, pic1, opts, work_dir / "results" / uuid.uuid4().hex, progress=progress)
        except UploadError as exc:
            return (*empty, f"**Refused:** {exc}")
        except ModelError as exc:
            return (*empty, f"**Cannot match:** {exc}.")
        except Exception as exc:  # noqa: BLE001 - never a traceback on the page
            _log_failure(exc)
            return (*empty, f"**The match failed** ({type(exc).__name__}); the server's log has the details.")
        plots, c = done["plots"], done["counts"]
        status = (f"{c['point_matches']} point matches and {c['line_matches']} line matches "
                  f"in {done['timings_ms'].get('total', 0):.0f} ms.")
        return (plots["point_matches"], plots["line_matches"], plots.get("inliers"), counts_html(c),
                timings_html(done["timings_ms"]), gr.update(value=done["json"], interactive=True), status)

    with gr.Blocks(title="LightGlueStick", analytics_enabled=False) as page:
        gr.Markdown("## LightGlueStick: point and line matching\nTwo images in: their point and line-segment "
                    "matches out, as `lightgluestick match` gives them.")
        pics = [gr.State(None), gr.State(None)]
        previews, uploads, example_button, match_button, status = _input_panel(gr)
        option_inputs = _options_panel(gr, default_options(), stored)
        outputs = _result_panel(gr)
        for i, which in enumerate(IMAGE_NAMES):
            outs = [pics[i], previews[i], status]
            uploads[i].upload(lambda f, w=which: _take_upload(f, w, work_dir), uploads[i], outs,
                              concurrency_limit=None)
            previews[i].input(lambda v, w=which: _take_paste(v, w, work_dir), previews[i], outs,
                              concurrency_limit=None)
        example_button.click(example, None, [pics[0], previews[0], pics[1], previews[1], uploads[0], uploads[1], status],
                             concurrency_limit=None)
        match_button.click(run, [*pics, *option_inputs], [*outputs, status], concurrency_limit=1,
                           concurrency_id="match")
    page.queue(default_concurrency_limit=1, max_size=queue_size, api_open=False)
    return page


def _same(value: Any, stored: float | None) -> bool:
    """Whether a page value is the checkpoint's stored value (then ``None`` is passed, as ``Pipeline()``)."""
    try:
        return stored is not None and abs(float(value) - stored) < 1e-9
    except (TypeError, ValueError):
        return False


def _log_failure(exc: BaseException) -> None:
    """An unexpected failure: the traceback goes to the server's stderr, never to the page."""
    import traceback

    print("lightgluestick web: a request failed:", file=sys.stderr)
    traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)


# --------------------------------------------------------------------------- the server

def free_port(host: str = DEFAULT_HOST) -> int:
    """A TCP port nothing listens on at ``host`` now."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _clean_up(work_dir: Path, restore_env: dict[str, str | None]) -> None:
    """Remove the page's temporary folder and put the environment variables back."""
    shutil.rmtree(work_dir, ignore_errors=True)
    for k, v in restore_env.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


class Server:
    """A running page at ``url``; :meth:`close` stops it and removes its temporary folder ``work_dir``."""

    def __init__(self, page, url: str, work_dir: Path, matcher: Matcher, restore_env: dict[str, str | None]):
        self.page, self.url, self.work_dir, self.matcher = page, url, work_dir, matcher
        self._restore_env = restore_env
        self.closed = False

    def close(self) -> None:
        """Stop serving and remove the temporary folder (uploads, previews, results)."""
        if self.closed:
            return
        self.closed = True
        try:
            self.page.close()
        finally:
            _clean_up(self.work_dir, self._restore_env)

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start(host: str = DEFAULT_HOST, port: int = 0, device: str | None = None,
          queue_size: int = DEFAULT_QUEUE_SIZE, matcher: Matcher | None = None) -> Server:
    """The :class:`Server` of the page, served in the background on ``host`` (default: this machine only) and
    ``port`` (0: a free one); ``queue_size`` matches may wait; ``matcher``: None, a new one on ``device``."""
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"port must be 0 (a free one) or in 1..65535, got {port!r}")
    if not host:
        raise ValueError("host must be an address, e.g. 127.0.0.1")
    if queue_size < 1:
        raise ValueError(f"queue size must be >= 1, got {queue_size}")
    if device is not None:
        from .frontend import resolve_device

        resolve_device(device)  # a malformed or missing device fails before any model is built
    work_dir = Path(tempfile.mkdtemp(prefix="lightgluestick-web-"))
    env = {"GRADIO_TEMP_DIR": str(work_dir / "gradio"), "GRADIO_ANALYTICS_ENABLED": "False",
           "HF_HUB_DISABLE_TELEMETRY": "1"}
    restore = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        require_gradio()
        matcher = matcher or Matcher(device=device)
        page = build_page(matcher, work_dir, queue_size=queue_size)
        port = port or free_port(host)
        page.launch(server_name=host, server_port=port, share=False, prevent_thread_lock=True, quiet=True,
                    show_error=False, ssr_mode=False, inbrowser=False, max_file_size=MAX_UPLOAD_BYTES,
                    allowed_paths=[str(work_dir)], css=_CSS, enable_monitoring=False,
                    footer_links=["gradio", "settings"], run_history=False)
    except BaseException:
        _clean_up(work_dir, restore)
        raise
    shown_host = f"[{host}]" if ":" in host else host
    return Server(page, f"http://{shown_host}:{port}/", work_dir, matcher, restore)


# --------------------------------------------------------------------------- the command

def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick web``."""
    p.add_argument("--host", default=DEFAULT_HOST,
                   help="address to listen on (127.0.0.1: this machine only; 0.0.0.0 opens it to the network)")
    p.add_argument("--port", type=_int_arg("--port", 0, 65535, "0 (a free one) or in 1..65535"), default=0,
                   help="TCP port (0: a free one)")
    options.add_device(p, default=FrontendConfig.device)
    p.add_argument("--queue-size", type=_int_arg("--queue-size", 1, None, ">= 1"), default=DEFAULT_QUEUE_SIZE,
                   help="matches that may wait behind the running one (one runs at a time)")


def _int_arg(flag: str, lo: int, hi: int | None, allowed: str):
    """An argparse type: an integer in ``lo..hi`` (``hi`` None: no upper bound), else an error naming ``flag``."""
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be an integer, got {s!r}") from None
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"{flag} must be {allowed}, got {v}")
        return v

    return parse


def run(args) -> int:
    """``lightgluestick web``: serve the page until Ctrl+C (or SIGTERM), then remove its temporary folder."""
    import signal

    require_gradio()  # the extra to install, before any model is loaded
    print("lightgluestick web: loading the matcher ...", file=sys.stderr, flush=True)
    server = start(host=args.host, port=args.port, device=args.device, queue_size=args.queue_size)

    def stop(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop) if threading.current_thread() is threading.main_thread() else None
    try:
        print(f"lightgluestick web: serving on {server.url} (Ctrl+C stops it)", flush=True)
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("lightgluestick web: stopped", file=sys.stderr)
    finally:
        server.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


__all__ = ["MatchOptions", "Matcher", "Picture", "Server", "UploadError", "WEB_EXTRA", "build_page", "counts_html",
           "default_options", "explain_image_error", "read_picture", "require_gradio", "start", "run", "add_arguments"]
