"""Synthetic homography pairs for training (docs/reference.md §1.1).

:class:`HomographyPairs` turns a folder (or list) of images into a torch ``Dataset`` of pairs: two
independent random warps of one image (:func:`lightgluestick_lab.sampling.sample_homography_pair`),
each photometrically augmented on its own (:class:`lightgluestick_lab.train.augment.LGAugmentation`).
Pair ``k`` is a pure function of ``(seed, k)`` (and of the epoch when ``resample_each_epoch``): the
same seed gives the same pairs in any order, in any worker, on any machine.

Images of ``../shared/data/line_images`` are split by scene into ``train.txt`` / ``val.txt``
(see its ``SOURCE.md``); :func:`image_list` reads such a list.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from lightgluestick.io import load_image
from lightgluestick.paths import data_root
from lightgluestick_lab.sampling import (
    sample_homography_corners,
    sample_homography_pair,
    sample_rotation_homographies,
    sample_zoom_homographies,
    warp_pair,
)

from .augment import Identity, LGAugmentation
from .config import HOMOGRAPHY_KINDS

__all__ = ["IMAGE_SUFFIXES", "image_list", "line_images_split", "HomographyPairs", "DEFAULT_HOMOGRAPHY",
           "SAMPLER_KINDS", "sample_training_homographies", "pairs_options", "sampler_settings"]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".ppm", ".pgm", ".bmp", ".tif", ".tiff", ".webp")

# LightGlueStick homography config (GF configs/superpoint+lsd+lightgluestick_homography.yaml#L8-10; §1.1)
DEFAULT_HOMOGRAPHY = {"difficulty": 0.7, "translation": 1.0, "max_angle": 45.0, "n_angles": 10,
                      "min_convexity": 0.05}

#: kinds of :func:`sample_training_homographies` (``TrainConfig.homography_mix`` keys)
SAMPLER_KINDS = HOMOGRAPHY_KINDS

PathLike = str | os.PathLike


def _check_mix(mix: dict[str, float]) -> tuple[tuple[str, ...], np.ndarray]:
    if not isinstance(mix, dict) or not mix or set(mix) - set(SAMPLER_KINDS):
        raise ValueError(f"mix must map some of {list(SAMPLER_KINDS)} to weights, got {mix!r}")
    kinds = tuple(k for k in SAMPLER_KINDS if k in mix)
    w = np.array([float(mix[k]) for k in kinds])
    if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"mix weights must be finite, >= 0 and not all 0, got {mix!r}")
    return kinds, w / w.sum()


def sample_training_homographies(
    shape: tuple[float, float],
    patch_shape: tuple[int, int],
    rng: np.random.Generator,
    mix: dict[str, float],
    zoom_range: Sequence[float] = (2.0, 8.0),
    max_rotation: float = 180.0,
    perspective: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, str, float]:
    """Two views of one source image for training at inference conditions.

    One kind is drawn with the ``mix`` weights, then:

    * ``perspective``: two independent §1.1 warps (:func:`~lightgluestick_lab.sampling.sample_homography_corners`,
      options ``perspective``, default :data:`DEFAULT_HOMOGRAPHY`); the reference's sampler, scale changes
      of about 1-2x and rotations up to +-31.5 deg;
    * ``zoom``: one view shows a region ``s`` times smaller than the other, ``s`` log-uniform in
      ``zoom_range`` (:func:`~lightgluestick_lab.sampling.sample_zoom_homographies`, the suite's
      ``synthetic_large_scale`` sampler);
    * ``rotation``: an in-plane rotation uniform in ``[-max_rotation, max_rotation]`` degrees about the patch
      centre (:func:`~lightgluestick_lab.sampling.sample_rotation_homographies`, the suite's
      ``synthetic_large_rotation`` sampler).

    For ``zoom`` and ``rotation`` the two views are swapped with probability 1/2, so that zooming in and
    out both occur.

    Returns:
        ``H0``, ``H1`` (``[3, 3]``, source pixels -> patch pixels of view 0 / 1), the kind, and its
        parameter: ``s`` of view 1 relative to view 0 (``zoom``; below 1 when swapped), the angle in
        degrees (``rotation``), or NaN (``perspective``).
    """
    kinds, p = _check_mix(mix)
    kind = kinds[int(rng.choice(len(kinds), p=p))] if len(kinds) > 1 else kinds[0]
    if kind == "perspective":
        opts = {**DEFAULT_HOMOGRAPHY, **(perspective or {})}
        H0, _, _ = sample_homography_corners(shape, patch_shape, rng, **opts)
        H1, _, _ = sample_homography_corners(shape, patch_shape, rng, **opts)
        return H0, H1, kind, float("nan")
    if kind == "zoom":
        lo, hi = (float(v) for v in zoom_range)
        H0, H1, value = sample_zoom_homographies(shape, patch_shape, rng, min_scale=lo, max_scale=hi)
    else:
        H0, H1, value = sample_rotation_homographies(shape, patch_shape, rng, max_angle=float(max_rotation))
    if rng.uniform() < 0.5:
        H0, H1 = H1, H0
        value = 1.0 / value if kind == "zoom" else -value
    return H0, H1, kind, float(value)


def sampler_settings(cfg) -> dict[str, object]:
    """The sampler entries of a :class:`~lightgluestick_lab.train.config.TrainConfig` that an export must record:
    empty for the reference's sampler alone, so that its caches, which record no sampler entry, keep matching."""
    mix = {k: float(v) for k, v in dict(cfg.homography_mix).items() if float(v) > 0}
    if set(mix) == {"perspective"}:
        return {}
    return {"homography_mix": mix, "zoom_range": [float(v) for v in cfg.zoom_range],
            "max_rotation": float(cfg.max_rotation)}


def pairs_options(cfg) -> dict[str, object]:
    """:class:`HomographyPairs` keyword arguments of a config (patch shape, augmentation, sampler)."""
    st = sampler_settings(cfg)
    return {"patch_shape": tuple(cfg.patch_shape), "augment": cfg.augment, "mix": st.get("homography_mix"),
            "zoom_range": tuple(cfg.zoom_range), "max_rotation": float(cfg.max_rotation)}


def image_list(source: PathLike | Sequence[PathLike]) -> list[Path]:
    """Image paths from a folder (its image files, sorted), a ``.txt`` list (one path per line, relative
    to the list's folder; blank lines and ``#`` comments skipped) or a sequence of paths.

    Raises ``ValueError`` when the source does not exist, a listed file is missing, or nothing is found.
    """
    if isinstance(source, (str, os.PathLike)):
        p = Path(source)
        if p.is_dir():
            paths = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file())
            if not paths:
                # a dataset folder with an images/ sub-folder
                sub = p / "images"
                if sub.is_dir():
                    paths = sorted(q for q in sub.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            where = f"folder '{p}'"
        elif p.is_file():
            lines = [ln.strip() for ln in p.read_text().splitlines()]
            paths = [p.parent / ln for ln in lines if ln and not ln.startswith("#")]
            where = f"list '{p}'"
        else:
            raise ValueError(f"image source not found: '{p}' (a folder, a .txt list, or a list of paths)")
    elif isinstance(source, Sequence):
        paths = [Path(s) for s in source]
        where = "the given list"
    else:
        raise TypeError(f"images must be a folder, a .txt list or a list of paths, got {type(source).__name__}")
    if not paths:
        raise ValueError(f"no images in {where}")
    missing = [str(q) for q in paths if not q.is_file()]
    if missing:
        raise ValueError(f"{len(missing)} image(s) of {where} not found, e.g. '{missing[0]}'")
    return paths


def line_images_split(split: str = "train") -> Path:
    """The scene-disjoint split list ``line_images/{train,val}.txt`` under :func:`lightgluestick.paths.data_root`."""
    if split not in ("train", "val"):
        raise ValueError(f"split must be 'train' or 'val', got {split!r}")
    return data_root() / "line_images" / f"{split}.txt"


def _to_hwc(img: torch.Tensor) -> np.ndarray:
    x = img
    if x.shape[0] == 1:
        x = x.expand(3, -1, -1)
    return np.ascontiguousarray(x.permute(1, 2, 0).cpu().numpy(), dtype=np.float32)


class HomographyPairs(Dataset):
    """Pairs of random warps of one image, with their homography.

    Args:
        images: a folder, a ``.txt`` list (e.g. :func:`line_images_split`) or a list of image paths.
        n_pairs: number of pairs (default: one per image, as the reference).
        seed: base seed of the pair list and of every pair's warps and augmentations.
        patch_shape: ``(W, H)`` of both views (reference: 640 x 480).
        augment: apply the §1.1 "lg" photometric augmentation to each view independently (p = 0.75),
            or pass an object with the :class:`LGAugmentation` call signature.
        homography: overrides of :data:`DEFAULT_HOMOGRAPHY`.
        resample_each_epoch: make pair ``k`` depend on the epoch set by :meth:`set_epoch` too
            (default False: the same pairs every epoch, a fixed set like the feature cache).
        mix: weights of the sampler kinds (:func:`sample_training_homographies`); None (default): the
            reference's §1.1 sampler alone, its random numbers drawn exactly as without a mixture.
        zoom_range, max_rotation: the ``zoom`` and ``rotation`` kinds' ranges.

    Item ``k`` is a dict: ``image0``, ``image1`` ``[3, H, W]`` float32 in [0, 1]; ``H_0to1`` ``[3, 3]``
    float32 (view-0 pixels to view-1 pixels, pixel centres at integers); ``image_size0/1`` ``[2]``
    float32 ``(W, H)``; ``index`` (k) and ``source`` (the image's index in :attr:`paths`).
    """

    def __init__(
        self,
        images: PathLike | Sequence[PathLike],
        n_pairs: int | None = None,
        seed: int = 0,
        patch_shape: tuple[int, int] = (640, 480),
        augment: bool | object = True,
        homography: dict | None = None,
        resample_each_epoch: bool = False,
        mix: dict[str, float] | None = None,
        zoom_range: Sequence[float] = (2.0, 8.0),
        max_rotation: float = 180.0,
    ):
        self.paths = image_list(images)
        if n_pairs is None:
            n_pairs = len(self.paths)
        if isinstance(n_pairs, bool) or not isinstance(n_pairs, int) or n_pairs < 1:
            raise ValueError(f"n_pairs must be a positive integer, got {n_pairs!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        try:
            pw, ph = (int(v) for v in patch_shape)
        except (TypeError, ValueError):
            raise ValueError(f"patch_shape must be (W, H), got {patch_shape!r}") from None
        if pw < 16 or ph < 16:
            raise ValueError(f"patch_shape must be at least 16 x 16, got {patch_shape!r}")
        unknown = set(homography or {}) - set(DEFAULT_HOMOGRAPHY)
        if unknown:
            raise ValueError(f"unknown homography options {sorted(unknown)}; known: {sorted(DEFAULT_HOMOGRAPHY)}")
        self.n_pairs = n_pairs
        self.seed = seed
        self.patch_shape = (pw, ph)
        self.homography = {**DEFAULT_HOMOGRAPHY, **(homography or {})}
        if augment is True:
            self.augment = LGAugmentation()
        elif augment is False or augment is None:
            self.augment = Identity()
        elif callable(augment):
            self.augment = augment
        else:
            raise TypeError(f"augment must be a bool or a callable, got {type(augment).__name__}")
        self.resample_each_epoch = bool(resample_each_epoch)
        if mix is not None:
            _check_mix(mix)
        try:
            zr = tuple(float(v) for v in zoom_range)
        except (TypeError, ValueError):
            raise ValueError(f"zoom_range must be (min, max), got {zoom_range!r}") from None
        if len(zr) != 2 or not 1.0 <= zr[0] <= zr[1]:
            raise ValueError(f"zoom_range must be (min, max) with 1 <= min <= max, got {zoom_range!r}")
        if not 0.0 <= float(max_rotation) <= 180.0:
            raise ValueError(f"max_rotation must be in [0, 180] degrees, got {max_rotation!r}")
        self.mix, self.zoom_range, self.max_rotation = (dict(mix) if mix else None), zr, float(max_rotation)
        self.epoch = 0
        # image of each pair: shuffled passes over the images, seeded by `seed` only
        order_rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED]))
        reps = -(-n_pairs // len(self.paths))
        self.sources = np.concatenate([order_rng.permutation(len(self.paths)) for _ in range(reps)])[:n_pairs]

    def __len__(self) -> int:
        return self.n_pairs

    def set_epoch(self, epoch: int) -> None:
        """Epoch of the next items (matters only with ``resample_each_epoch``)."""
        self.epoch = int(epoch)

    def pair_rng(self, index: int) -> np.random.Generator:
        """The generator behind pair ``index`` (warps, then the two augmentations)."""
        key = [self.seed, int(index)] + ([self.epoch] if self.resample_each_epoch else [])
        return np.random.default_rng(np.random.SeedSequence(key))

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not -self.n_pairs <= index < self.n_pairs:
            raise IndexError(f"pair {index} out of range [0, {self.n_pairs})")
        index = index % self.n_pairs
        src = int(self.sources[index])
        img, _ = load_image(self.paths[src])
        rng = self.pair_rng(index)
        if self.mix is None:  # the reference's sampler, the random numbers drawn as without a mixture
            v0, v1, H = sample_homography_pair(_to_hwc(img), rng, self.patch_shape, **self.homography)
        else:
            hwc = _to_hwc(img)
            H0, H1, _, _ = sample_training_homographies((hwc.shape[1], hwc.shape[0]), self.patch_shape, rng, self.mix,
                                                        self.zoom_range, self.max_rotation, self.homography)
            v0, v1, H = warp_pair(hwc, H0, H1, self.patch_shape)
        views = []
        for v in (v0, v1):
            t = torch.from_numpy(np.ascontiguousarray(v.transpose(2, 0, 1))).clamp_(0, 1)
            views.append(self.augment(t, rng).contiguous())
        size = torch.tensor(self.patch_shape, dtype=torch.float32)
        return {
            "image0": views[0],
            "image1": views[1],
            # float32 like the reference (GF homographies.py#L42, #L252)
            "H_0to1": torch.from_numpy(H.astype(np.float32)),
            "image_size0": size.clone(),
            "image_size1": size.clone(),
            "index": torch.tensor(index),
            "source": torch.tensor(src),
        }
