"""Photometric augmentation of the homography stage, the "lg" recipe (docs/reference.md §1.1), on kornia.

The reference runs an albumentations ``Compose`` with probability **p = 0.75**, independently on each
view (GF ``datasets/augmentations.py#L99-163``, ``#L221-243``). albumentations is not a dependency here
(it installs a second OpenCV wheel), so every op maps to kornia:

=====  ===================================================  =================================================
step   albumentations (reference, uint8)                    here (float RGB in [0, 1])
=====  ===================================================  =================================================
1      RandomGamma p=0.1, gamma_limit (15, 65)              ``K.RandomGamma(gamma=(0.15, 0.65))``: x ** g
2      HueSaturationValue p=0.1: hue ±20 (of 180),          ``kornia.color`` HSV round trip with additive
       sat ±30 (of 255), val (-100, -40) (of 255)           shifts: hue ±40 deg, sat ±30/255, val (-100, -40)/255
3      OneOf p=0.1, equal weights: Blur(3..9),              one of: ``K.RandomBoxBlur`` (odd k in 3..9),
       MotionBlur(3..25), ISONoise(), ImageCompression()    ``K.RandomMotionBlur((3, 25))``, ``K.RandomGaussianNoise``
                                                            (std U(0.005, 0.03): **approximation** of ISONoise),
                                                            ``K.RandomJPEG((99, 100))`` (the albumentations default)
4      Blur p=0.1, blur_limit (3, 9)                        ``K.RandomBoxBlur``, odd k in {3, 5, 7, 9}
5      MotionBlur p=0.1, (3, 25), allow_shifted=False       ``K.RandomMotionBlur((3, 25), angle=180, direction=0)``
6      RandomBrightnessContrast p=0.5, brightness           ``K.RandomContrast((0.7, 1.0))`` (x * a) then
       (-0.4, 0), contrast (-0.3, 0): x * a + b             ``K.RandomBrightness((0.6, 1.0))`` (x + b)
7      CLAHE p=0.2, clip (1, 4), tiles 8x8, on LAB L        ``kornia.enhance.equalize_clahe`` on the LAB L channel
=====  ===================================================  =================================================

Known differences: no uint8 quantisation between ops; ISONoise (Poisson luminance + hue noise) is
replaced by Gaussian noise of a similar size. Which ops run is decided by an explicit
:class:`numpy.random.Generator`; kornia's own parameter sampling runs inside
``torch.random.fork_rng`` seeded from it, so the result depends only on that generator.
"""

from __future__ import annotations

import math

import kornia
import kornia.augmentation as K
import numpy as np
import torch

__all__ = ["LGAugmentation", "Identity"]


class Identity:
    """No augmentation (same call signature as :class:`LGAugmentation`)."""

    def __call__(self, image: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        return image.clone()


class LGAugmentation:
    """The §1.1 "lg" photometric recipe. Call ``aug(image [3, H, W] float in [0, 1], rng) -> [3, H, W]``.

    Args:
        p: probability that the chain runs at all (0.75: the dataset default survives the config merge).
    """

    def __init__(self, p: float = 0.75):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p must be in [0, 1], got {p}")
        self.p = float(p)
        self.gamma = K.RandomGamma(gamma=(0.15, 0.65), gain=(1.0, 1.0), p=1.0)
        self.box = {k: K.RandomBoxBlur(kernel_size=(k, k), p=1.0) for k in (3, 5, 7, 9)}
        self.motion = K.RandomMotionBlur(kernel_size=(3, 25), angle=180.0, direction=0.0, p=1.0)
        self.jpeg = K.RandomJPEG(jpeg_quality=(99.0, 100.0), p=1.0)
        self.contrast = K.RandomContrast(contrast=(0.7, 1.0), p=1.0)
        self.brightness = K.RandomBrightness(brightness=(0.6, 1.0), p=1.0)

    # --- ops on [1, 3, H, W] -------------------------------------------------------------
    def _hsv(self, x: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        dh = rng.uniform(-20.0, 20.0) * 2.0 * math.pi / 180.0  # OpenCV hue units are 2 degrees
        ds = rng.uniform(-30.0, 30.0) / 255.0
        dv = rng.uniform(-100.0, -40.0) / 255.0
        hsv = kornia.color.rgb_to_hsv(x)
        h = torch.remainder(hsv[:, 0:1] + dh, 2 * math.pi)
        s = (hsv[:, 1:2] + ds).clamp(0, 1)
        v = (hsv[:, 2:3] + dv).clamp(0, 1)
        return kornia.color.hsv_to_rgb(torch.cat([h, s, v], 1)).clamp(0, 1)

    def _box(self, x: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        return self.box[int(rng.choice([3, 5, 7, 9]))](x)

    def _noise(self, x: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        std = float(rng.uniform(0.005, 0.03))
        return K.RandomGaussianNoise(mean=0.0, std=std, p=1.0)(x).clamp(0, 1)

    def _jpeg(self, x: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        h, w = x.shape[-2:]
        ph, pw = (-h) % 16, (-w) % 16  # kornia's JPEG works on 16x16 macro blocks
        xp = torch.nn.functional.pad(x, (0, pw, 0, ph), mode="replicate") if (ph or pw) else x
        return self.jpeg(xp)[..., :h, :w].clamp(0, 1)

    def _clahe(self, x: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        clip = float(rng.uniform(1.0, 4.0))
        lab = kornia.color.rgb_to_lab(x)
        L = kornia.enhance.equalize_clahe(lab[:, 0:1] / 100.0, clip_limit=clip, grid_size=(8, 8))
        return kornia.color.lab_to_rgb(torch.cat([L * 100.0, lab[:, 1:]], 1)).clamp(0, 1)

    def __call__(self, image: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
        if not isinstance(image, torch.Tensor) or image.ndim != 3 or image.shape[0] not in (1, 3):
            raise ValueError(f"image must be a tensor [3, H, W] (or [1, H, W]), got "
                             f"{getattr(image, 'shape', type(image).__name__)}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        gray = image.shape[0] == 1
        x = (image.expand(3, -1, -1) if gray else image)[None].float().clamp(0, 1)
        seed = int(rng.integers(0, 2**62))
        if rng.uniform() >= self.p:
            return image.clone()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            if rng.uniform() < 0.1:
                x = self.gamma(x)
            if rng.uniform() < 0.1:
                x = self._hsv(x, rng)
            if rng.uniform() < 0.1:
                choice = int(rng.integers(0, 4))
                x = [self._box, lambda t, r: self.motion(t), self._noise, self._jpeg][choice](x, rng)
            if rng.uniform() < 0.1:
                x = self._box(x, rng)
            if rng.uniform() < 0.1:
                x = self.motion(x)
            if rng.uniform() < 0.5:
                x = self.brightness(self.contrast(x))
            if rng.uniform() < 0.2:
                x = self._clahe(x, rng)
        out = x[0].clamp(0, 1).to(image.dtype)
        if gray:
            out = kornia.color.rgb_to_grayscale(out[None])[0]
        return out
