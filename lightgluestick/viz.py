"""Pictures of detections and matches (layer 2, matplotlib with the Agg backend; nothing is shown).

All functions take images as ``[C, H, W]`` float tensors in [0, 1] or ``[H, W(, 3)]`` numpy
arrays, coordinates as (x, y) pixels (pixel centres at integers), and write a PNG to ``path``.
"""

from __future__ import annotations

import os
from typing import Optional, Sequence, Union

import numpy as np
import torch

ArrayLike = Union[np.ndarray, torch.Tensor]


def _np(x: ArrayLike) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().float().numpy()
    return np.asarray(x)


def _img(image: ArrayLike) -> np.ndarray:
    a = _np(image)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[2] not in (1, 3):
        a = a.transpose(1, 2, 0)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.dtype == np.uint8:
        a = a.astype(np.float32) / 255.0
    return np.clip(a, 0, 1)


def _figure(images: Sequence[np.ndarray], dpi: int = 100):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    hs = [im.shape[0] for im in images]
    ws = [im.shape[1] for im in images]
    h = max(hs)
    fig, axes = plt.subplots(1, len(images), figsize=(sum(ws) / dpi, h / dpi + 0.3), dpi=dpi,
                             gridspec_kw={"width_ratios": ws})
    axes = np.atleast_1d(axes)
    for ax, im in zip(axes, images):
        ax.imshow(im, cmap="gray" if im.ndim == 2 else None, vmin=0, vmax=1)
        ax.set_axis_off()
        ax.set_xlim(-0.5, im.shape[1] - 0.5)
        ax.set_ylim(im.shape[0] - 0.5, -0.5)
    fig.subplots_adjust(left=0, right=1, top=1, bottom=0, wspace=0.01)
    return fig, axes


def _save(fig, path: Union[str, os.PathLike]) -> None:
    import matplotlib.pyplot as plt

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=fig.dpi)
    plt.close(fig)


def _colours(n: int) -> np.ndarray:
    import matplotlib

    if n == 0:
        return np.zeros((0, 4))
    cmap = matplotlib.colormaps["hsv"]
    rng = np.random.default_rng(0)  # fixed permutation: neighbouring matches get distinct hues
    return cmap(rng.permutation(n) / max(n, 1))


def plot_lines(images: Sequence[ArrayLike], lines: Sequence[ArrayLike], path, title: Optional[str] = None) -> None:
    """Detected segments ``[L, 2, 2]`` on each image (orange) with endpoints (cyan)."""
    ims = [_img(i) for i in images]
    fig, axes = _figure(ims)
    for ax, ls in zip(axes, lines):
        ls = _np(ls).reshape(-1, 2, 2)
        for seg in ls:
            ax.plot(seg[:, 0], seg[:, 1], color="orange", linewidth=1.2)
        if len(ls):
            ax.scatter(ls[:, :, 0].ravel(), ls[:, :, 1].ravel(), c="cyan", s=3, linewidths=0)
    if title:
        axes[0].set_title(title, fontsize=8, loc="left")
    _save(fig, path)


def plot_line_matches(image0: ArrayLike, image1: ArrayLike, lines0: ArrayLike, lines1: ArrayLike,
                      matches: ArrayLike, path, title: Optional[str] = None) -> None:
    """Matched segments, one distinct colour per match; ``matches`` ``[M, 2]`` indices into the lines."""
    fig, axes = _figure([_img(image0), _img(image1)])
    l0, l1 = _np(lines0).reshape(-1, 2, 2), _np(lines1).reshape(-1, 2, 2)
    m = _np(matches).reshape(-1, 2).astype(int)
    cols = _colours(len(m))
    for c, (i, j) in zip(cols, m):
        axes[0].plot(l0[i, :, 0], l0[i, :, 1], color=c, linewidth=2)
        axes[1].plot(l1[j, :, 0], l1[j, :, 1], color=c, linewidth=2)
    axes[0].set_title(title or f"{len(m)} line matches", fontsize=8, loc="left", color="k")
    _save(fig, path)


def plot_point_matches(image0: ArrayLike, image1: ArrayLike, kpts0: ArrayLike, kpts1: ArrayLike,
                       matches: ArrayLike, path, scores: Optional[ArrayLike] = None,
                       title: Optional[str] = None, max_lines: int = 500) -> None:
    """Point matches as connecting lines coloured by score (red = 0 → green = 1)."""
    from matplotlib.patches import ConnectionPatch

    fig, axes = _figure([_img(image0), _img(image1)])
    k0, k1 = _np(kpts0).reshape(-1, 2), _np(kpts1).reshape(-1, 2)
    m = _np(matches).reshape(-1, 2).astype(int)
    s = np.ones(len(m)) if scores is None else _np(scores).reshape(-1)
    order = np.argsort(-s)[:max_lines]
    axes[0].scatter(k0[:, 0], k0[:, 1], c="lime", s=1, linewidths=0)
    axes[1].scatter(k1[:, 0], k1[:, 1], c="lime", s=1, linewidths=0)
    for idx in order:
        i, j = m[idx]
        c = (1 - s[idx], s[idx], 0.0, 0.8)
        fig.add_artist(ConnectionPatch(xyA=k0[i], xyB=k1[j], coordsA="data", coordsB="data",
                                       axesA=axes[0], axesB=axes[1], color=c, linewidth=0.6))
    axes[0].set_title(title or f"{len(m)} point matches", fontsize=8, loc="left")
    _save(fig, path)


__all__ = ["plot_lines", "plot_line_matches", "plot_point_matches"]
