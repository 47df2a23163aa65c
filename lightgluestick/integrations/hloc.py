"""LightGlueStick as a matcher of hloc (cvg/Hierarchical-Localization), in the shape of its ``matchers/``.

hloc's ``match_features`` loads the ``BaseModel`` subclass of ``hloc/matchers/<name>.py`` and feeds it one
pair at a time: every dataset of both feature groups with the suffix ``0`` / ``1`` (batch dimension, float),
plus ``image0/1`` carrying the image size; it stores ``matches0`` and ``matching_scores0``.
:class:`LightGlueStickHloc` follows that contract without importing hloc; put :data:`HLOC_SHIM` into
``hloc/matchers/`` (:func:`install_hloc_shim`) and use :data:`confs` ``["lightgluestick"]``
(docs/integrations.md). Descriptor sizes the weights do not take, and DoG features (SIFT / SOSNet), are
refused with a ValueError naming the conf that matches them.

Inputs (``[B, ...]``): ``keypoints0/1`` [B, N, 2], ``descriptors0/1`` [B, D, N], ``image0/1`` or
``image_size0/1`` [B, 2] (W, H) unless ``official_frontend``; optional ``scores0/1``, and from a
``features.h5`` of ``lightgluestick extract``: ``lines_junc_idx0/1``, ``line_scores0/1`` (points and lines
then matched jointly) and ``matcher_keypoints0/1`` / ``matcher_image_size0/1`` (used when both present, so
the matches equal ``match-pairs``'). Outputs: ``matches0/1`` [B, N] int64 (-1 = unmatched),
``matching_scores0/1``, ``line_matches0/1`` [B, L], ``line_matching_scores0/1``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from copy import copy
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..collection.checks import check_hloc_view
from .common import DESCRIPTOR_DIM, build_matcher

#: entries for ``hloc.match_features.confs`` (``output``: the matches file's stem, ``model``: the conf)
confs: dict[str, dict[str, Any]] = {
    "lightgluestick": {"output": "matches-lightgluestick", "model": {"name": "lightgluestick", "features": "aliked"}},
    "lightgluestick-disk": {"output": "matches-lightgluestick-disk",
                            "model": {"name": "lightgluestick", "features": "disk"}},
}

#: the file to put at ``hloc/matchers/lightgluestick.py``: hloc's dynamic_load takes the one BaseModel
#: subclass *defined in* that module, so the shim defines it, mixing hloc's BaseModel into ours
HLOC_SHIM = '''"""hloc matcher 'lightgluestick': LightGlueStick from the lightgluestick package (this file was
written by lightgluestick.integrations.hloc.install_hloc_shim; see that module for the inputs)."""
from lightgluestick.integrations.hloc import LightGlueStickHloc

from ..utils.base_model import BaseModel


class LightGlueStick(LightGlueStickHloc, BaseModel):
    pass
'''

_OUTPUT_KEYS = ("matches0", "matching_scores0", "matches1", "matching_scores1", "line_matches0",
                "line_matching_scores0", "line_matches1", "line_matching_scores1")


class HlocModel(nn.Module):
    """The call contract of hloc's ``BaseModel`` (``hloc/utils/base_model.py``) without hloc; a missing input
    key is a ``KeyError`` naming it (hloc asserts)."""

    default_conf: dict[str, Any] = {}
    required_inputs: list[str] = []

    def __init__(self, conf: Mapping[str, Any] | None = None) -> None:
        nn.Module.__init__(self)  # not super(): with hloc's BaseModel mixed in, its __init__ would run twice
        if conf is not None and not isinstance(conf, Mapping):
            raise TypeError(f"conf must be a dict, got {type(conf).__name__}")
        self.conf = conf = {**self.default_conf, **(conf or {})}
        self.required_inputs = copy(self.required_inputs)
        self._init(conf)

    def forward(self, data: Mapping[str, Any]) -> dict[str, Any]:
        missing = [k for k in self.required_inputs if k not in data]
        if missing:
            raise KeyError(f"missing input key(s) {missing} (hloc's features file must hold them)")
        return self._forward(data)

    def _init(self, conf: dict[str, Any]) -> None:
        raise NotImplementedError

    def _forward(self, data: Mapping[str, Any]) -> dict[str, Any]:
        raise NotImplementedError


class LightGlueStickHloc(HlocModel):
    """LightGlueStick in hloc's matcher shape (inputs and outputs in the module docstring).

    ``conf`` keys: ``features`` (``"aliked"``, ``"disk"``, ``"superpoint"``: the default weights and the
    descriptor size), ``weights`` (name or path; None: the default for ``features``), ``input_dim`` (None:
    from ``features``), ``depth_confidence`` / ``width_confidence`` (-1 = off, the defaults, as
    ``match-pairs``), ``filter_threshold`` (None: the checkpoint's), ``lines`` (use the lines when the
    features carry them), ``official_frontend`` (give the matcher no image size, as the official
    SuperPoint front-end does), ``device`` (None: where hloc moves the model).
    """

    default_conf: dict[str, Any] = {
        "name": "lightgluestick", "features": "aliked", "weights": None, "input_dim": None,
        "depth_confidence": -1.0, "width_confidence": -1.0, "filter_threshold": None, "lines": True,
        "official_frontend": False, "device": "cpu",
    }
    required_inputs: list[str] = ["keypoints0", "descriptors0", "keypoints1", "descriptors1"]

    def _init(self, conf: dict[str, Any]) -> None:
        unknown = sorted(set(conf) - set(self.default_conf))
        if unknown:
            raise ValueError(f"unknown conf key(s) {unknown}; known: {sorted(self.default_conf)}")
        # built on the CPU (hloc calls .to(device) on the model afterwards)
        self.net = build_matcher(conf["weights"], conf["features"], conf["input_dim"], conf["device"],
                                 **{k: conf[k] for k in ("depth_confidence", "width_confidence", "filter_threshold")})
        #: the descriptor size the weights take
        self.input_dim = int(self.net.conf.input_dim)

    def _view(self, data: Mapping[str, Any], i: int) -> dict[str, Any]:
        check_hloc_view(data, i)  # shapes, dtypes and index ranges of what hloc read from the features file
        desc = data[f"descriptors{i}"]
        kp = data[f"keypoints{i}"]
        if kp.ndim != 3 or kp.shape[-1] != 2:
            raise ValueError(f"keypoints{i} must be [B, N, 2], got {tuple(kp.shape)}")
        B, N = kp.shape[0], kp.shape[1]
        if desc.ndim != 3 or desc.shape[0] != B or desc.shape[2] != N:
            raise ValueError(f"descriptors{i} must be [B, D, N] (hloc's layout) with N = {N}, got {tuple(desc.shape)}")
        dev = next(self.net.parameters()).device
        size = None
        mk, ms = data.get(f"matcher_keypoints{i}"), data.get(f"matcher_image_size{i}")
        if mk is not None and ms is not None:
            kp, size = mk, ms.reshape(B, 2)
        elif f"image_size{i}" in data:
            size = data[f"image_size{i}"].reshape(B, 2)
        elif f"image{i}" in data:
            h, w = data[f"image{i}"].shape[-2:]
            size = torch.tensor([[float(w), float(h)]] * B)
        elif not self.conf["official_frontend"]:
            raise KeyError(f"image{i} or image_size{i} is needed for the matcher's normalisation")
        out: dict[str, Any] = {
            f"keypoints{i}": kp.to(dev, torch.float32),
            f"descriptors{i}": desc.to(dev, torch.float32).transpose(1, 2).contiguous(),
        }
        if f"scores{i}" in data:
            out[f"keypoint_scores{i}"] = data[f"scores{i}"].to(dev, torch.float32).reshape(B, N)
        jidx = data.get(f"lines_junc_idx{i}")
        if self.conf["lines"] and jidx is not None:
            jidx = jidx.to(dev).round().long().reshape(B, -1, 2)
            if jidx.numel() and (int(jidx.min()) < 0 or int(jidx.max()) >= N):
                raise ValueError(f"lines_junc_idx{i} must index the {N} keypoints{i}")
            ls = data.get(f"line_scores{i}")
            out[f"lines_junc_idx{i}"] = jidx
            out[f"line_scores{i}"] = (ls.to(dev, torch.float32).reshape(B, -1) if ls is not None
                                      else torch.ones(jidx.shape[:2], device=dev))
            k = out[f"keypoints{i}"]
            out[f"lines{i}"] = torch.gather(k, 1, jidx.reshape(B, -1, 1).expand(-1, -1, 2)).reshape(B, -1, 2, 2)
        else:
            out[f"lines_junc_idx{i}"] = torch.zeros((B, 0, 2), dtype=torch.long, device=dev)
            out[f"line_scores{i}"] = torch.zeros((B, 0), device=dev)
            out[f"lines{i}"] = torch.zeros((B, 0, 2, 2), device=dev)
        view: dict[str, Any] = {}
        if size is not None and not self.conf["official_frontend"]:
            view["image_size"] = size.to(dev, torch.float32)
        out[f"view{i}"] = view
        return out

    def _check_features(self, data: Mapping[str, Any], i: int) -> None:
        """Refuse features the weights were not made for, naming the conf that matches them."""
        dog = [k for k in (f"scales{i}", f"oris{i}") if k in data]
        if dog:
            raise ValueError(
                f"image {i}'s features carry {', '.join(repr(k[:-1]) for k in dog)}: they are hloc's DoG features "
                f"(extract_features.confs 'sift' / 'sosnet'), which the LightGlueStick weights were not made for; "
                f"match them with hloc's match_features.confs['NN-ratio']")
        dim = int(data[f"descriptors{i}"].shape[1]) if data[f"descriptors{i}"].ndim == 3 else -1
        if dim != self.input_dim:
            ours = [n for n, c in confs.items() if DESCRIPTOR_DIM[c["model"]["features"]] == dim]
            hint = (f"use confs[{ours[0]!r}] of lightgluestick.integrations.hloc" if ours else
                    "match them with hloc's match_features.confs['superpoint+lightglue'] (SuperPoint), or give "
                    "this model features='superpoint' and SuperPoint LightGlueStick weights (weights=PATH)"
                    if dim == 256 else "use a matcher conf made for these features")
            from ..matching.validate import check_descriptor_dim

            check_descriptor_dim(self.input_dim, dim, f"the weights of conf features={self.conf['features']!r}",
                                 f"descriptors{i}", hint=f": {hint}")

    @torch.inference_mode()
    def _forward(self, data: Mapping[str, Any]) -> dict[str, Any]:
        for i in (0, 1):
            self._check_features(data, i)
        inputs = self._view(data, 0)
        inputs.update(self._view(data, 1))
        pred = self.net(inputs)
        return {k: pred[k] for k in _OUTPUT_KEYS if k in pred}


def install_hloc_shim(matchers_dir: str | os.PathLike, name: str = "lightgluestick",
                      overwrite: bool = False) -> Path:
    """Write :data:`HLOC_SHIM` as ``<matchers_dir>/<name>.py`` (``matchers_dir``: hloc's ``hloc/matchers``
    folder; ``name``: what ``conf["model"]["name"]`` says). A different file already there is refused
    (``ValueError``) unless ``overwrite``. Returns the path."""
    folder = Path(matchers_dir)
    if not folder.is_dir():
        raise ValueError(f"hloc matchers folder not found: '{folder}'")
    if not name.isidentifier():
        raise ValueError(f"name must be a Python module name, got {name!r}")
    path = folder / f"{name}.py"
    if path.exists() and path.read_text() != HLOC_SHIM and not overwrite:
        raise ValueError(f"'{path}' exists and is not our shim: pass overwrite=True to replace it")
    path.write_text(HLOC_SHIM)
    return path


__all__ = ["LightGlueStickHloc", "HlocModel", "confs", "HLOC_SHIM", "install_hloc_shim"]
