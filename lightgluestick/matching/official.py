"""The official LightGlueStick surface of :class:`~lightgluestick.matching.LightGlueStick`.

Code written for the official package (``aubingazhib/LightGlueStick``) builds the matcher from one conf
dict, ``LightGlueStick({"weights": path, "depth_confidence": 0.95})``, and reads ``net.conf.<key>``,
``net.default_conf``, ``net.required_data_keys``, ``net.url`` and ``net.eye_mask``: :func:`parse_official_conf`
checks such a dict and splits it for our constructor, :class:`OfficialConfView` (a base of
:class:`~lightgluestick.matching.LightGlueStickConfig`) makes ``model.conf`` answer the official keys while
``dataclasses.asdict(conf)`` stays our fields, and :class:`OfficialModel` (a base of the matcher) holds the
official class attributes and ``eye_mask``. What each official key does here: docs/official.md.
"""

from __future__ import annotations

import copy
import difflib
import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch

from ..weights import REGISTRY

__all__ = ["OFFICIAL_CONF", "OFFICIAL_DEFAULT_CONF", "OFFICIAL_BASE_CONF", "OFFICIAL_REQUIRED_DATA_KEYS",
           "OFFICIAL_URL", "OfficialConf", "OfficialConfView", "OfficialModel", "parse_official_conf"]

#: the official class's ``default_conf``
OFFICIAL_DEFAULT_CONF: dict[str, Any] = {
    "name": "lightgluestick", "input_dim": 256, "add_scale_ori": False, "descriptor_dim": 256, "n_layers": 9,
    "num_heads": 4, "flash": True, "depth_confidence": -1, "width_confidence": -1, "filter_threshold": 0.1,
    "weights": None, "max_num_lines": 600,
}
#: the entries the official base model merges in
OFFICIAL_BASE_CONF: dict[str, Any] = {
    "loss": {"gamma": 1.0, "fn": "nll", "nll_balancing": 0.5}, "trainable": True,
    "freeze_batch_normalization": False, "timeit": False,
}
#: the merged official conf, in the official order: what ``dict(model.conf)`` holds
OFFICIAL_CONF: dict[str, Any] = {**OFFICIAL_DEFAULT_CONF, **OFFICIAL_BASE_CONF}
#: the official ``required_data_keys`` (our forward needs fewer; a missing one it needs is a ValueError)
OFFICIAL_REQUIRED_DATA_KEYS: tuple[str, ...] = (
    "view0", "view1", "keypoints0", "keypoints1", "descriptors0", "descriptors1", "keypoint_scores0",
    "keypoint_scores1", "lines0", "lines1", "lines_junc_idx0", "lines_junc_idx1", "line_scores0", "line_scores1",
)
#: the official release checkpoint (the official class's ``url``)
OFFICIAL_URL: str = REGISTRY["lightgluestick-official"].url or ""

#: official keys that are fields of our config (the rest are kept in the view's ``_official`` dict)
_SHARED = ("input_dim", "descriptor_dim", "n_layers", "num_heads", "depth_confidence", "width_confidence",
           "filter_threshold")
_OWN = tuple(k for k in OFFICIAL_CONF if k not in _SHARED)


class OfficialConfView:
    """The official keys on our config dataclass (a base class; adds no dataclass field).

    Attributes: our fields, plus the official-only keys (``name``, ``add_scale_ori``, ``flash``, ``weights``,
    ``max_num_lines``, ``loss``, ``trainable``, ``freeze_batch_normalization``, ``timeit``; official defaults
    unless the conf dict set them). Mapping access (``conf[key]``, ``in``, ``keys()``, ``items()``, ``get()``,
    ``dict(conf)``) covers exactly the official keys; :meth:`to_official` returns them as a plain dict.
    """

    def __getattr__(self, name: str) -> Any:  # only called for names not found the usual way
        if name in _OWN:
            own = self.__dict__.setdefault("_official", {})
            if name not in own:
                own[name] = copy.deepcopy(OFFICIAL_CONF[name])
            return own[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _OWN:
            self.__dict__.setdefault("_official", {})[name] = value
        else:
            object.__setattr__(self, name, value)

    def keys(self) -> list[str]:
        """The official keys (:data:`OFFICIAL_CONF`'s order)."""
        return list(OFFICIAL_CONF)

    def __getitem__(self, key: str) -> Any:
        if key not in OFFICIAL_CONF:
            raise KeyError(f"{key!r} is not an official LightGlueStick conf key; keys: {list(OFFICIAL_CONF)}")
        return getattr(self, key)

    def __contains__(self, key: object) -> bool:
        return key in OFFICIAL_CONF

    def __iter__(self):
        return iter(OFFICIAL_CONF)

    def get(self, key: str, default: Any = None) -> Any:
        return self[key] if key in OFFICIAL_CONF else default

    def items(self) -> list[tuple[str, Any]]:
        return [(k, self[k]) for k in OFFICIAL_CONF]

    def values(self) -> list[Any]:
        return [self[k] for k in OFFICIAL_CONF]

    def to_official(self) -> dict[str, Any]:
        """The merged official conf as a plain dict (``loss`` copied)."""
        return {k: copy.deepcopy(v) for k, v in self.items()}


@dataclass
class OfficialConf:
    """A checked official conf dict, split for our constructor.

    Attributes:
        weights: what our constructor reads: a registry name, or an already loaded checkpoint dict.
        options: our constructor's keyword options (only the keys the caller gave).
        extras: the official-only entries, merged over their defaults (stored on ``model.conf``).
    """

    weights: Any
    options: dict[str, Any] = field(default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)

    def apply(self, model: torch.nn.Module) -> None:
        """Store the official-only entries on ``model.conf`` and apply ``trainable``."""
        for k, v in self.extras.items():
            setattr(model.conf, k, v)
        if not self.extras["trainable"]:
            for p in model.parameters():
                p.requires_grad_(False)


def _unknown(keys, valid, where: str) -> ValueError:
    parts = []
    for k in keys:
        close = difflib.get_close_matches(str(k), list(valid), n=1)
        parts.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    return ValueError(f"unknown key(s) in the {where}: {', '.join(parts)}; valid keys: {list(valid)}")


def _flag(key: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise TypeError(f"conf[{key!r}] must be True or False, got {v!r}")
    return v


def _number(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise TypeError(f"conf[{key!r}] must be a finite number, got {v!r}")
    return v


def parse_official_conf(conf: Mapping[str, Any]) -> OfficialConf:
    """Check ``conf`` (any subset of :data:`OFFICIAL_CONF`'s keys; a dict or an OmegaConf ``DictConfig``) and
    split it for our constructor; the weights are resolved (if needed downloaded) last.

    Raises:
        ValueError: an unknown key (named, with the valid keys), ``add_scale_ori=True``, a bad value.
        TypeError: a value of the wrong type.
        lightgluestick.weights.WeightsNotFoundError: the official release is needed but can neither be
            found nor downloaded (the message names the URL and the folder to put it in).
    """
    if not isinstance(conf, Mapping):
        raise TypeError(f"the conf must be a dict, got {type(conf).__name__}")
    given = dict(conf)
    bad = [k for k in given if k not in OFFICIAL_CONF]
    if bad:
        raise _unknown(bad, OFFICIAL_CONF, "LightGlueStick conf")
    options: dict[str, Any] = {}
    extras = {k: copy.deepcopy(OFFICIAL_CONF[k]) for k in _OWN}
    for key, v in given.items():
        if key in ("input_dim", "descriptor_dim", "n_layers", "num_heads", "max_num_lines"):
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"conf[{key!r}] must be a positive int, got {v!r}")
            (options if key in _SHARED else extras)[key] = v
        elif key in ("depth_confidence", "width_confidence", "filter_threshold"):
            options[key] = float(_number(key, v))
        elif key == "name":
            if v is not None and not isinstance(v, str):
                raise TypeError(f"conf['name'] must be a string, got {v!r}")
            extras[key] = v
        elif key == "add_scale_ori":
            if _flag(key, v):
                raise ValueError("conf['add_scale_ori']=True is not supported: the official weights encode positions "
                                 "only (leave it False)")
            extras[key] = v
        elif key in ("flash", "trainable", "freeze_batch_normalization", "timeit"):
            extras[key] = _flag(key, v)
        elif key == "loss":
            if not isinstance(v, Mapping):
                raise TypeError(f"conf['loss'] must be a dict, got {type(v).__name__}")
            bad = [k for k in v if k not in OFFICIAL_CONF["loss"]]
            if bad:
                raise _unknown(bad, OFFICIAL_CONF["loss"], "LightGlueStick conf['loss']")
            extras[key] = {**extras[key], **dict(v)}
        elif key == "weights":
            if v is not None and not isinstance(v, (str, os.PathLike)):
                raise TypeError(f"conf['weights'] must be a path, a weights name or None, got {type(v).__name__}")
            extras[key] = None if v is None else str(v)
    return OfficialConf(weights=_official_weights(given.get("weights")), options=options, extras=extras)


def _official_weights(weights: Any) -> Any:
    """What our constructor reads for the official ``weights`` entry: a registry name as it is; a file
    loaded as the official class loads it (Python objects beyond tensors allowed, as there); None or a
    path that does not exist: the official release (found in or downloaded to torch hub's folder)."""
    from ..weights import official_release
    from .checkpoints import read_weights

    if weights is not None and str(weights) != "lightgluestick-official":
        key = str(weights)
        if key in REGISTRY:
            return key
        path = Path(os.path.expanduser(key))
        if path.is_file():
            return read_weights(path, allow_pickle=True)[0]
        if path.exists():
            raise ValueError(f"conf['weights'] {key!r} is not a file")
        warnings.warn(f"conf['weights'] {key!r} does not exist: using the official release, as the official class "
                      "does", stacklevel=4)
    return read_weights(official_release(), allow_pickle=True)[0]


class OfficialModel:
    """The official class attributes of the matcher (a base of :class:`~lightgluestick.matching.LightGlueStick`).

    Attributes:
        default_conf: the official ``default_conf`` (:data:`OFFICIAL_DEFAULT_CONF`; with the base model's
            entries: :data:`OFFICIAL_CONF`).
        required_data_keys: the official list of input keys.
        url: the official release checkpoint.
        eye_mask: ``[1, n, n]`` float identity, ``n = 2 * conf.max_num_lines`` (1200 by default), built on the
            model's device at first use, then moved by ``.to()`` (a non-persistent buffer: never in the
            ``state_dict``). The official class builds its line mask from it; this matcher does not need it,
            so replacing it (e.g. by a larger identity) changes no result.
    """

    default_conf: ClassVar[dict[str, Any]] = OFFICIAL_DEFAULT_CONF
    required_data_keys: ClassVar[list[str]] = list(OFFICIAL_REQUIRED_DATA_KEYS)
    url: ClassVar[str] = OFFICIAL_URL

    @property
    def eye_mask(self) -> torch.Tensor:
        buffers = self.__dict__["_buffers"]
        if buffers.get("eye_mask") is None:
            n = 2 * int(self.conf.max_num_lines)
            self._set_eye_mask(torch.eye(n, device=self.confidence_thresholds.device)[None])
        return buffers["eye_mask"]

    @eye_mask.setter
    def eye_mask(self, value: torch.Tensor) -> None:
        self._set_eye_mask(value)

    def _set_eye_mask(self, value: Any) -> None:
        if not isinstance(value, torch.Tensor) or value.dim() != 3 or value.shape[0] != 1 \
                or value.shape[1] != value.shape[2]:
            shape = list(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
            raise ValueError(f"eye_mask must be a [1, n, n] tensor (an identity), got {shape}")
        # a non-persistent buffer (register_buffer would call this property back through hasattr)
        self.__dict__["_buffers"]["eye_mask"] = value
        self.__dict__["_non_persistent_buffers_set"].add("eye_mask")
