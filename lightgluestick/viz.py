"""The pictures the CLI writes: :mod:`lightgluestick.viz2d` drawn into a bare
``matplotlib.figure.Figure`` (no pyplot, so matplotlib's backend is never switched), saved as PNG.

Images: ``[C, H, W]`` float tensors in [0, 1] or ``[H, W(, 3)]`` arrays; coordinates (x, y) pixels,
pixel centres at integers. Figures have a fixed height (``viz2d.FIGURE_HEIGHT`` inches at ``DPI``),
so their size does not grow with the images' pixels.
"""

from __future__ import annotations

import os
from typing import Optional, Sequence, Union


from . import viz2d
from .viz2d import ArrayLike, as_numpy as _np

DPI = 150


def _figure(images: Sequence[ArrayLike], titles=None):
    from matplotlib.figure import Figure

    fig = Figure()
    axes = viz2d.plot_images(images, titles=titles, dpi=DPI, fig=fig)
    return fig, axes


def _save(fig, path: Union[str, os.PathLike]) -> None:
    viz2d.save_plot(path, fig=fig)


def plot_lines(images: Sequence[ArrayLike], lines: Sequence[ArrayLike], path, title: Optional[str] = None) -> None:
    """Detected segments ``[L, 2, 2]`` on each image (orange) with endpoints (cyan)."""
    fig, axes = _figure(images)
    viz2d.plot_lines(lines, axes=axes)
    if title:
        viz2d.add_text(0, title, fs=8, axes=axes)
    _save(fig, path)


def plot_line_matches(image0: ArrayLike, image1: ArrayLike, lines0: ArrayLike, lines1: ArrayLike,
                      matches: ArrayLike, path, title: Optional[str] = None) -> None:
    """All matched segments, one distinct colour per match; ``matches`` ``[M, 2]`` indices into the lines."""
    fig, axes = _figure([image0, image1])
    l0, l1 = _np(lines0).reshape(-1, 2, 2), _np(lines1).reshape(-1, 2, 2)
    m = _np(matches).reshape(-1, 2).astype(int)
    viz2d.plot_line_matches(l0[m[:, 0]], l1[m[:, 1]], axes=axes)
    viz2d.add_text(0, title or f"{len(m)} line matches (all drawn)", fs=8, axes=axes)
    _save(fig, path)


def plot_point_matches(image0: ArrayLike, image1: ArrayLike, kpts0: ArrayLike, kpts1: ArrayLike,
                       matches: ArrayLike, path, scores: Optional[ArrayLike] = None,
                       title: Optional[str] = None) -> None:
    """All point matches, coloured by score (red 0 -> green 1, colour bar), both ends marked;
    unmatched keypoints as small grey dots."""
    fig, axes = _figure([image0, image1])
    k0, k1 = _np(kpts0).reshape(-1, 2), _np(kpts1).reshape(-1, 2)
    m = _np(matches).reshape(-1, 2).astype(int)
    viz2d.plot_keypoints([k0, k1], colors="lightgrey", ps=1.5, a=0.6, axes=axes)
    viz2d.plot_matches(k0[m[:, 0]], k1[m[:, 1]], scores=scores, lw=0.5, ps=3, axes=axes)
    viz2d.add_text(0, title or f"{len(m)} point matches (all drawn)", fs=8, axes=axes)
    _save(fig, path)


def plot_inliers(image0: ArrayLike, image1: ArrayLike, kpts0: ArrayLike, kpts1: ArrayLike, point_matches: ArrayLike,
                 point_inliers: ArrayLike, lines0: ArrayLike, lines1: ArrayLike, line_matches: ArrayLike,
                 line_inliers: ArrayLike, path, title: Optional[str] = None) -> None:
    """RANSAC verdicts of a homography fit: inlier matches green, outliers red (points and lines)."""
    fig, axes = _figure([image0, image1])
    k0, k1 = _np(kpts0).reshape(-1, 2), _np(kpts1).reshape(-1, 2)
    pm = _np(point_matches).reshape(-1, 2).astype(int)
    pin = _np(point_inliers).reshape(-1).astype(bool)
    l0, l1 = _np(lines0).reshape(-1, 2, 2), _np(lines1).reshape(-1, 2, 2)
    lm = _np(line_matches).reshape(-1, 2).astype(int)
    lin = _np(line_inliers).reshape(-1).astype(bool)
    for sel, colour in ((~pin, "red"), (pin, "lime")):
        viz2d.plot_matches(k0[pm[sel, 0]], k1[pm[sel, 1]], color=colour, lw=0.5, ps=3, a=0.7, axes=axes)
    for sel, colour in ((~lin, "red"), (lin, "lime")):
        viz2d.plot_line_matches(l0[lm[sel, 0]], l1[lm[sel, 1]], color=colour, lw=2, axes=axes)
    viz2d.add_text(0, title or f"homography inliers: {int(pin.sum())}/{len(pm)} points, {int(lin.sum())}/{len(lm)} lines",
                   fs=8, axes=axes)
    _save(fig, path)


__all__ = ["plot_lines", "plot_line_matches", "plot_point_matches", "plot_inliers", "DPI"]
