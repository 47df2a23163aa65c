"""2-D pictures in LightGlue's ``viz2d`` shape: draw into the current figure, show or save it yourself.

>>> from lightgluestick import viz2d
>>> axes = viz2d.plot_images([im0, im1])                   # a new figure, fixed height
>>> viz2d.plot_matches(kpts0[m[:, 0]], kpts1[m[:, 1]], scores=s)   # coloured by score, colour bar
>>> viz2d.plot_line_matches(lines0[lm[:, 0]], lines1[lm[:, 1]])
>>> viz2d.save_plot("matches.png")

The ``save_*`` functions draw a whole picture into a bare figure and write it as PNG (the CLI's and
:meth:`lightgluestick.pipeline.MatchResult.plot`'s files).

Nothing here switches matplotlib's backend (notebooks keep theirs). Every function draws on
``axes`` when given, else on the axes of ``fig`` / the current figure; :func:`plot_images` with
``fig=matplotlib.figure.Figure()`` draws without pyplot at all (how the CLI writes its PNGs).
Images: ``[C, H, W]`` float tensors in [0, 1] or ``[H, W(, 3)]`` arrays (uint8 or float);
coordinates: (x, y) pixels, pixel centres at integers.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import torch

ArrayLike = np.ndarray | torch.Tensor

#: Figure height in inches at the default size; widths follow the images' aspect ratios.
FIGURE_HEIGHT = 4.5


def as_numpy(x: ArrayLike) -> np.ndarray:
    """A numpy view/copy of a tensor (float32 on the CPU) or an array-like."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().float().numpy()
    return np.asarray(x)


def to_display(image: ArrayLike) -> np.ndarray:
    """``[H, W]`` or ``[H, W, 3]`` float in [0, 1] from a tensor ``[C, H, W]`` or an array."""
    a = as_numpy(image)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[2] not in (1, 3):
        a = a.transpose(1, 2, 0)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.dtype == np.uint8:
        a = a.astype(np.float32) / 255.0
    elif a.dtype == np.uint16:
        a = a.astype(np.float32) / 65535.0
    return np.clip(a.astype(np.float32), 0, 1)


def _pyplot():
    import matplotlib.pyplot as plt  # importing pyplot never switches a backend already chosen

    return plt


def plot_images(images: Sequence[ArrayLike], titles: Sequence[str] | None = None, height: float = FIGURE_HEIGHT,
                dpi: int = 100, pad: float = 0.05, fig=None):
    """Images side by side in one row, at a fixed figure ``height`` (inches). Returns the axes.

    ``fig``: draw into this figure (e.g. ``matplotlib.figure.Figure()``, no pyplot); default: a new
    pyplot figure."""
    ims = [to_display(i) for i in images]
    if not ims:
        raise ValueError("plot_images needs at least one image")
    ratios = [im.shape[1] / im.shape[0] for im in ims]
    size = (sum(ratios) * height, height)
    if fig is None:
        fig = _pyplot().figure(figsize=size, dpi=dpi)
    else:
        fig.set_size_inches(*size)
        fig.set_dpi(dpi)
    axes = fig.subplots(1, len(ims), gridspec_kw={"width_ratios": ratios}, squeeze=False)[0]
    for k, (ax, im) in enumerate(zip(axes, ims, strict=True)):
        ax.imshow(im, cmap="gray" if im.ndim == 2 else None, vmin=0, vmax=1)
        ax.set_axis_off()
        ax.set_xlim(-0.5, im.shape[1] - 0.5)
        ax.set_ylim(im.shape[0] - 0.5, -0.5)
        if titles is not None and k < len(titles) and titles[k]:
            ax.set_title(titles[k], fontsize=9)
    fig.subplots_adjust(left=0, right=1, top=0.95 if titles else 1, bottom=0, wspace=pad)
    return axes


def _axes(axes, fig, n: int = 2):
    if axes is not None:
        return list(axes)
    fig = fig if fig is not None else _pyplot().gcf()
    got = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    if len(got) < n:
        raise ValueError(f"the figure has {len(got)} image axes, {n} needed: call plot_images first")
    return got[:n]


def plot_keypoints(kpts: Sequence[ArrayLike], colors: str | Sequence = "lime", ps: float = 4, axes=None, fig=None,
                   a: float = 1.0) -> None:
    """Keypoints ``[N, 2]`` per image (one array per axis)."""
    axes = _axes(axes, fig, len(kpts))
    if isinstance(colors, str) or (len(kpts) and not isinstance(colors, (list, tuple))):
        colors = [colors] * len(kpts)
    for ax, k, c in zip(axes, kpts, colors, strict=False):
        k = as_numpy(k).reshape(-1, 2)
        ax.scatter(k[:, 0], k[:, 1], c=c, s=ps, linewidths=0, alpha=a)


def score_colors(scores: ArrayLike, cmap: str = "RdYlGn") -> np.ndarray:
    """RGBA ``[K, 4]`` for scores in [0, 1] (red = 0, green = 1)."""
    import matplotlib

    s = np.clip(as_numpy(scores).reshape(-1), 0, 1)
    return matplotlib.colormaps[cmap](s)


def plot_matches(kpts0: ArrayLike, kpts1: ArrayLike, color=None, scores: ArrayLike | None = None, lw: float = 0.8,
                 ps: float = 4, a: float = 0.8, axes=None, fig=None, colorbar: bool = True,
                 cmap: str = "RdYlGn") -> None:
    """Matched points ``kpts0[k] <-> kpts1[k]`` (both ``[K, 2]``): every match is drawn as a line
    across the two images, both ends marked. Coloured by ``scores`` (with a colour bar) unless
    ``color`` is given."""
    from matplotlib.patches import ConnectionPatch

    ax0, ax1 = _axes(axes, fig, 2)
    figure = ax0.figure
    k0, k1 = as_numpy(kpts0).reshape(-1, 2), as_numpy(kpts1).reshape(-1, 2)
    if len(k0) != len(k1):
        raise ValueError(f"kpts0 and kpts1 must have the same length, got {len(k0)} and {len(k1)}")
    if color is not None:
        cols = np.broadcast_to(np.asarray(__import__("matplotlib").colors.to_rgba(color)), (len(k0), 4)) \
            if isinstance(color, str) else np.asarray(color)
    elif scores is not None:
        cols = score_colors(scores, cmap)
    else:
        cols = np.broadcast_to(np.array([0.0, 0.9, 0.0, 1.0]), (len(k0), 4))
    for (p, q), c in zip(zip(k0, k1, strict=True), cols, strict=False):
        figure.add_artist(ConnectionPatch(xyA=p, xyB=q, coordsA="data", coordsB="data", axesA=ax0, axesB=ax1,
                                          color=c, linewidth=lw, alpha=a, clip_on=True))
    ax0.scatter(k0[:, 0], k0[:, 1], c=cols, s=ps, linewidths=0)
    ax1.scatter(k1[:, 0], k1[:, 1], c=cols, s=ps, linewidths=0)
    if scores is not None and color is None and colorbar:
        add_score_colorbar(figure, [ax0, ax1], cmap)


def add_score_colorbar(fig, axes, cmap: str = "RdYlGn", label: str = "match score") -> None:
    """A horizontal colour bar for scores in [0, 1] under ``axes``."""
    import matplotlib
    from matplotlib.cm import ScalarMappable

    sm = ScalarMappable(norm=matplotlib.colors.Normalize(0, 1), cmap=matplotlib.colormaps[cmap])
    cax = fig.add_axes([0.35, 0.02, 0.3, 0.02], label="<colorbar>")
    cb = fig.colorbar(sm, cax=cax, orientation="horizontal")
    cb.set_label(label, fontsize=7)
    cb.ax.tick_params(labelsize=6)


def distinct_colors(n: int) -> np.ndarray:
    """``n`` RGBA colours with well-separated hues (a fixed permutation of the HSV wheel)."""
    import matplotlib

    if n == 0:
        return np.zeros((0, 4))
    rng = np.random.default_rng(0)
    return matplotlib.colormaps["hsv"](rng.permutation(n) / n)


def plot_lines(lines: Sequence[ArrayLike], line_colors: str | Sequence = "orange",
               point_colors: str | Sequence = "cyan", ps: float = 4, lw: float = 1.5, axes=None, fig=None) -> None:
    """Segments ``[L, 2, 2]`` per image (one array per axis), endpoints marked."""
    axes = _axes(axes, fig, len(lines))
    for k, (ax, ls) in enumerate(zip(axes, lines, strict=False)):
        ls = as_numpy(ls).reshape(-1, 2, 2)
        lc = line_colors if isinstance(line_colors, str) else line_colors[k]
        pc = point_colors if isinstance(point_colors, str) else point_colors[k]
        for seg in ls:
            ax.plot(seg[:, 0], seg[:, 1], color=lc, linewidth=lw)
        if len(ls):
            ax.scatter(ls[:, :, 0].ravel(), ls[:, :, 1].ravel(), c=pc, s=ps, linewidths=0)


def plot_line_matches(lines0: ArrayLike, lines1: ArrayLike, color=None, lw: float = 2.0, ps: float = 5,
                      axes=None, fig=None) -> None:
    """Matched segments ``lines0[k] <-> lines1[k]`` (both ``[M, 2, 2]``), one distinct colour per match."""
    ax0, ax1 = _axes(axes, fig, 2)
    l0, l1 = as_numpy(lines0).reshape(-1, 2, 2), as_numpy(lines1).reshape(-1, 2, 2)
    if len(l0) != len(l1):
        raise ValueError(f"lines0 and lines1 must have the same length, got {len(l0)} and {len(l1)}")
    cols = distinct_colors(len(l0)) if color is None else [color] * len(l0)
    for ax, ls in ((ax0, l0), (ax1, l1)):
        for seg, c in zip(ls, cols, strict=True):
            ax.plot(seg[:, 0], seg[:, 1], color=c, linewidth=lw)
            ax.scatter(seg[:, 0], seg[:, 1], color=[c], s=ps, linewidths=0)


def plot_color_line_matches(lines: Sequence[ArrayLike], correct_matches: ArrayLike | None = None, lw: float = 2.0,
                            indices: Sequence[int] = (0, 1), axes=None, fig=None) -> None:
    """Matched segments in the official demo's form: ``lines = [lines0, lines1]``, both ``[M, 2, 2]`` with
    ``lines0[k] <-> lines1[k]``, drawn on the axes ``indices`` of the current figure (or of ``fig``, or on
    ``axes``), one distinct colour per match.

    ``correct_matches``: optional ``[M]`` bool; the matches marked False are drawn faint (alpha 0.2)."""
    if len(lines) != len(indices):
        raise ValueError(f"plot_color_line_matches takes one line array per axis: {len(lines)} arrays, "
                         f"indices {tuple(indices)}")
    ls = [as_numpy(x).reshape(-1, 2, 2) for x in lines]
    if any(len(x) != len(ls[0]) for x in ls):
        raise ValueError(f"the matched line arrays must have the same length, got {[len(x) for x in ls]}")
    if axes is None:
        got = _axes(None, fig, max(indices) + 1)
        axes = [got[i] for i in indices]
    n = len(ls[0])
    alphas = np.ones(n)
    if correct_matches is not None:
        ok = as_numpy(correct_matches).astype(bool).reshape(-1)
        if len(ok) != n:
            raise ValueError(f"correct_matches has {len(ok)} entries for {n} matches")
        alphas[~ok] = 0.2
    cols = distinct_colors(n)
    for ax, segs in zip(axes, ls, strict=False):
        for seg, c, a in zip(segs, cols, alphas, strict=True):
            ax.plot(seg[:, 0], seg[:, 1], color=c, linewidth=lw, alpha=a)


def add_text(idx: int, text: str, pos=(0.01, 0.99), fs: int = 11, color: str = "w", lcolor: str = "k",
             axes=None, fig=None) -> None:
    """Text in the corner of image ``idx`` (with an outline, readable on any image)."""
    import matplotlib.patheffects as path_effects

    ax = _axes(axes, fig, idx + 1)[idx]
    t = ax.text(*pos, text, fontsize=fs, ha="left", va="top", color=color, transform=ax.transAxes)
    t.set_path_effects([path_effects.Stroke(linewidth=1.5, foreground=lcolor), path_effects.Normal()])


def save_plot(path: str | os.PathLike, fig=None, dpi: int | None = None) -> None:
    """Write ``fig`` (default: the current pyplot figure) to ``path`` (folders created), atomically: the
    picture is drawn into a temporary file in the same folder, fsynced and renamed onto ``path``
    (:func:`lightgluestick.durable.replace_durably`), so ``path`` is the old file or the whole new one.
    The format comes from ``path``'s suffix (matplotlib's default, PNG, without one).

    Raises :class:`lightgluestick.durable.StorageError` naming ``path`` for a full disk or a refused write."""
    from .durable import replace_durably, resolve_output, storage_error, temp_name, umask_mode

    fig = fig if fig is not None else _pyplot().gcf()
    try:
        os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    except OSError as exc:
        raise (storage_error(exc, path) or exc) from None
    suffix = os.path.splitext(os.fspath(path))[1].lstrip(".").lower()
    tmp = temp_name(resolve_output(path))
    try:
        with open(tmp, "wb") as fh:
            fig.savefig(fh, format=suffix or None, dpi=dpi if dpi is not None else fig.dpi)
        os.chmod(tmp, umask_mode())
        replace_durably(tmp, path)
    except OSError as exc:
        raise (storage_error(exc, path) or exc) from None
    finally:
        if tmp.exists():
            tmp.unlink()


# ------------------------------------------------------------------ whole pictures written to files
# Each draws into a bare ``matplotlib.figure.Figure`` (no pyplot, no backend switch) and saves a PNG: the
# pictures of the CLI and of ``MatchResult.plot``.

#: resolution of the PNGs the ``save_*`` functions write
DPI = 150


def _file_figure(images: Sequence[ArrayLike], titles=None):
    from matplotlib.figure import Figure

    fig = Figure()
    axes = plot_images(images, titles=titles, dpi=DPI, fig=fig)
    return fig, axes


def save_lines(images: Sequence[ArrayLike], lines: Sequence[ArrayLike], path, title: str | None = None) -> None:
    """Detected segments ``[L, 2, 2]`` on each image (orange) with endpoints (cyan)."""
    fig, axes = _file_figure(images)
    plot_lines(lines, axes=axes)
    if title:
        add_text(0, title, fs=8, axes=axes)
    save_plot(path, fig=fig)


def save_line_matches(image0: ArrayLike, image1: ArrayLike, lines0: ArrayLike, lines1: ArrayLike,
                      matches: ArrayLike, path, title: str | None = None) -> None:
    """All matched segments, one distinct colour per match; ``matches`` ``[M, 2]`` indices into the lines."""
    fig, axes = _file_figure([image0, image1])
    l0, l1 = as_numpy(lines0).reshape(-1, 2, 2), as_numpy(lines1).reshape(-1, 2, 2)
    m = as_numpy(matches).reshape(-1, 2).astype(int)
    plot_line_matches(l0[m[:, 0]], l1[m[:, 1]], axes=axes)
    add_text(0, title or f"{len(m)} line matches (all drawn)", fs=8, axes=axes)
    save_plot(path, fig=fig)


def save_point_matches(image0: ArrayLike, image1: ArrayLike, kpts0: ArrayLike, kpts1: ArrayLike,
                       matches: ArrayLike, path, scores: ArrayLike | None = None,
                       title: str | None = None) -> None:
    """All point matches, coloured by score (red 0 -> green 1, colour bar), both ends marked;
    unmatched keypoints as small grey dots."""
    fig, axes = _file_figure([image0, image1])
    k0, k1 = as_numpy(kpts0).reshape(-1, 2), as_numpy(kpts1).reshape(-1, 2)
    m = as_numpy(matches).reshape(-1, 2).astype(int)
    plot_keypoints([k0, k1], colors="lightgrey", ps=1.5, a=0.6, axes=axes)
    plot_matches(k0[m[:, 0]], k1[m[:, 1]], scores=scores, lw=0.5, ps=3, axes=axes)
    add_text(0, title or f"{len(m)} point matches (all drawn)", fs=8, axes=axes)
    save_plot(path, fig=fig)


def save_inliers(image0: ArrayLike, image1: ArrayLike, kpts0: ArrayLike, kpts1: ArrayLike, point_matches: ArrayLike,
                 point_inliers: ArrayLike, lines0: ArrayLike, lines1: ArrayLike, line_matches: ArrayLike,
                 line_inliers: ArrayLike, path, title: str | None = None) -> None:
    """RANSAC verdicts of a homography fit: inlier matches green, outliers red (points and lines)."""
    fig, axes = _file_figure([image0, image1])
    k0, k1 = as_numpy(kpts0).reshape(-1, 2), as_numpy(kpts1).reshape(-1, 2)
    pm = as_numpy(point_matches).reshape(-1, 2).astype(int)
    pin = as_numpy(point_inliers).reshape(-1).astype(bool)
    l0, l1 = as_numpy(lines0).reshape(-1, 2, 2), as_numpy(lines1).reshape(-1, 2, 2)
    lm = as_numpy(line_matches).reshape(-1, 2).astype(int)
    lin = as_numpy(line_inliers).reshape(-1).astype(bool)
    for sel, colour in ((~pin, "red"), (pin, "lime")):
        plot_matches(k0[pm[sel, 0]], k1[pm[sel, 1]], color=colour, lw=0.5, ps=3, a=0.7, axes=axes)
    for sel, colour in ((~lin, "red"), (lin, "lime")):
        plot_line_matches(l0[lm[sel, 0]], l1[lm[sel, 1]], color=colour, lw=2, axes=axes)
    summary = f"homography inliers: {int(pin.sum())}/{len(pm)} points, {int(lin.sum())}/{len(lm)} lines"
    add_text(0, title or summary, fs=8, axes=axes)
    save_plot(path, fig=fig)



__all__ = ["plot_images", "plot_keypoints", "plot_matches", "plot_lines", "plot_line_matches", "plot_color_line_matches", "add_text",
           "add_score_colorbar", "score_colors", "distinct_colors", "save_plot", "to_display", "as_numpy", "FIGURE_HEIGHT",
           "save_lines", "save_line_matches", "save_point_matches", "save_inliers", "DPI"]
