"""The official ``TwoViewPipeline(conf)``: a wireframe extractor and the matcher behind one conf dict.

The official demo's conf runs as written, on our :class:`~lightgluestick.frontend.Frontend` and
:class:`~lightgluestick.matching.LightGlueStick`:

>>> conf = {"name": "two_view_pipeline", "use_lines": True,
...         "extractor": {"name": "wireframe",
...                       "point_extractor": {"name": "superpoint", "max_num_keypoints": 2048, "trainable": False,
...                                           "dense_outputs": True, "force_num_keypoints": False},
...                       "line_extractor": {"name": "lsd", "max_num_lines": 250, "min_length": 15,
...                                          "force_num_lines": False, "trainable": False},
...                       "wireframe_params": {"merge_points": True, "merge_line_endpoints": True, "nms_radius": 3}},
...         "matcher": {"name": "lightgluestick", "depth_confidence": -1, "trainable": False},
...         "ground_truth": {"from_pose_depth": False}}
>>> pipe = TwoViewPipeline(conf).to(device).eval()
>>> pred = pipe({"view0": {"image": image0}, "view1": {"image": image1}})   # [1, C, H, W] in [0, 1]

SuperPoint's weights (non-commercial) are never shipped: give ``point_extractor["weights"]`` or put
``superpoint_v1.pth`` (URL in the message) in torch hub's ``checkpoints`` folder, or use ``{"name":
"aliked"}`` (shipped BSD-3 weights; the matcher then defaults to ours). With SuperPoint the front-end is
the official one (its coordinate frame, as the official pipeline; pytlsd for the lines when installed).

Output (batch size 1; ``i`` = 0, 1): the official keys, ``keypoints{i}`` ``[1, N, 2]`` (junctions first),
``lines{i}``, ``lines_junc_idx{i}``, ``pl_associativity{i}``, ... (docs/official.md), then every matcher output
(:mod:`lightgluestick.matching.lightgluestick`).
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .frontend import Frontend
from .matching import FEATURE_DIMS, LightGlueStick
from .matching.official import OFFICIAL_CONF
from .matching.validate import check_descriptor_dim
from .types import Wireframe, pair_inputs
from .weights import REGISTRY, matcher_weights

__all__ = ["TwoViewPipeline"]

#: keys of each conf block; a value in ``_FIXED`` must be that value (what this front-end computes)
_TOP = ("name", "use_lines", "extractor", "matcher", "ground_truth", "filter", "solver", "allow_no_extract",
        "run_gt_in_forward", "trainable", "freeze_batch_normalization", "timeit")
_EXTRACTOR = ("name", "point_extractor", "line_extractor", "wireframe_params", "trainable",
              "freeze_batch_normalization", "timeit")
_POINTS = ("name", "max_num_keypoints", "weights", "trainable", "dense_outputs", "sparse_outputs", "force_num_keypoints",
           "legacy_sampling", "nms_radius", "detection_threshold", "remove_borders", "refinement_radius",
           "descriptor_dim", "has_detector", "has_descriptor", "max_num_keypoints_val", "randomize_keypoints_training",
           "freeze_batch_normalization", "timeit")
_LINES = ("name", "max_num_lines", "min_length", "force_num_lines", "method", "n_jobs", "trainable",
          "freeze_batch_normalization", "timeit")
_WIREFRAME = ("merge_points", "merge_line_endpoints", "nms_radius")
_FIXED = {
    "point_extractor": {"force_num_keypoints": False, "legacy_sampling": True, "nms_radius": 4,
                        "detection_threshold": 0.005, "remove_borders": 4, "refinement_radius": 0,
                        "has_detector": True, "has_descriptor": True, "randomize_keypoints_training": False},
    "line_extractor": {"force_num_lines": False},
    "wireframe_params": {"merge_points": True, "merge_line_endpoints": True},
    "pipeline": {"use_lines": True, "run_gt_in_forward": False},
}


def _block(conf: Mapping[str, Any], key: str, valid, where: str) -> dict[str, Any]:
    value = conf.get(key)
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise TypeError(f"{where}[{key!r}] must be a dict, got {type(value).__name__}")
    block = dict(value)
    _check_keys(block, valid, f"{where}[{key!r}]")
    return block


def _check_keys(block: Mapping[str, Any], valid, where: str) -> None:
    bad = [k for k in block if k not in valid]
    if bad:
        raise ValueError(f"unknown key(s) {bad} in the TwoViewPipeline conf {where}; valid keys: {list(valid)}")


def _check_fixed(block: Mapping[str, Any], name: str, where: str) -> None:
    for k, want in _FIXED[name].items():
        if k in block and block[k] != want:
            raise ValueError(f"TwoViewPipeline conf {where}[{k!r}] = {block[k]!r} is not supported: this front-end "
                             f"computes {k} = {want!r} (use lightgluestick.Frontend for other settings)")


def _limit(block: Mapping[str, Any], key: str, where: str, default: int | None) -> int | None:
    v = block.get(key, default)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"{where}[{key!r}] must be an int or None, got {v!r}")
    return None if v < 0 else v


def _superpoint_weights(block: Mapping[str, Any]) -> Path:
    given = block.get("weights")
    if given is not None:
        return Path(given)
    spec = REGISTRY["superpoint"]
    folder = Path(torch.hub.get_dir()) / "checkpoints"
    if (folder / spec.filename).is_file():
        return folder / spec.filename
    raise ValueError(
        f"SuperPoint weights ({spec.licence}) are not shipped: download {spec.url} into {folder}, or give their "
        "path as point_extractor['weights'], or use point_extractor={'name': 'aliked'}")


class TwoViewPipeline(nn.Module):
    """The official two-view pipeline conf on our front-end and matcher.

    Args:
        conf: the official conf dict (module docstring): ``extractor`` = a ``wireframe`` of a
            ``point_extractor`` (``superpoint``, or ``aliked`` / ``disk``) and a ``line_extractor``
            (``lsd``: ``max_num_lines`` (None or -1: no limit), ``min_length``, and ``method`` ``"pytlsd"`` /
            ``"opencv"``, default pytlsd when installed), ``wireframe_params.nms_radius`` (the junction merge
            radius, 3); ``matcher`` = the official matcher conf (:class:`~lightgluestick.matching.LightGlueStick`'s
            dict door). ``ground_truth``, ``filter`` and ``solver`` may only be empty (their ``name`` None).

    Attributes:
        frontend: the :class:`~lightgluestick.frontend.Frontend` doing the extraction (no resizing);
        extractor: its point extractor (an ``nn.Module``); matcher: the matcher.

    Raises:
        ValueError: an unknown key (named, with the valid ones), a setting this front-end does not compute,
            SuperPoint without weights (the message says where to get them), a ground-truth model.
        TypeError: a block that is not a dict or a value of the wrong type.
    """

    def __init__(self, conf: Mapping[str, Any]) -> None:
        super().__init__()
        if not isinstance(conf, Mapping):
            raise TypeError(f"TwoViewPipeline takes the conf dict, got {type(conf).__name__}")
        conf = dict(conf)
        _check_keys(conf, _TOP, "")
        _check_fixed(conf, "pipeline", "")
        for key in ("ground_truth", "filter", "solver"):
            block = conf.get(key) or {}
            if not isinstance(block, Mapping):
                raise TypeError(f"conf[{key!r}] must be a dict, got {type(block).__name__}")
            if block.get("name") is not None or any(bool(v) for k, v in block.items() if k != "name"):
                raise ValueError(f"conf[{key!r}] = {dict(block)} is not supported here: ground truth, filters and "
                                 "solvers are in lightgluestick_lab and lightgluestick.geometry")
        ex = _block(conf, "extractor", _EXTRACTOR, "")
        if ex.get("name", "wireframe") != "wireframe":
            raise ValueError(f"conf['extractor']['name'] must be 'wireframe', got {ex.get('name')!r}")
        blocks = {k: _block(ex, k, valid, "['extractor']")
                  for k, valid in (("point_extractor", _POINTS), ("line_extractor", _LINES), ("wireframe_params", _WIREFRAME))}
        for k, block in blocks.items():
            _check_fixed(block, k, f"['extractor'][{k!r}]")
        pts, lns, wf = blocks.values()
        features = str(pts.get("name", "superpoint")).lower()
        if features not in FEATURE_DIMS:
            raise ValueError(f"point_extractor['name'] must be one of {sorted(FEATURE_DIMS)}, got {pts.get('name')!r}")
        check_descriptor_dim(pts.get("descriptor_dim"), FEATURE_DIMS[features], "point_extractor['descriptor_dim'] and "
                             "the descriptors it names", f"{features} features")
        if lns.get("name", "lsd") != "lsd":
            raise ValueError(f"line_extractor['name'] must be 'lsd', got {lns.get('name')!r}")
        method = lns.get("method") or ("pytlsd" if importlib.util.find_spec("pytlsd") else "opencv")
        min_length = lns.get("min_length", 15)
        if isinstance(min_length, bool) or not isinstance(min_length, (int, float)) or not math.isfinite(min_length) \
                or min_length < 0:
            raise ValueError(f"line_extractor['min_length'] must be a number >= 0, got {min_length!r}")
        radius = wf.get("nms_radius", 3)
        options: dict[str, Any] = dict(
            features=features, lines=method, max_keypoints=_limit(pts, "max_num_keypoints", "point_extractor", None),
            max_lines=_limit(lns, "max_num_lines", "line_extractor", None), merge_radius=radius, resize=None,
            max_pixels=None, device="cpu")
        if features == "superpoint":
            options["superpoint_weights"] = _superpoint_weights(pts)
        elif pts.get("weights") is not None:
            raise ValueError(f"point_extractor['weights'] is for SuperPoint; {features} uses its shipped weights")
        mconf = _block(conf, "matcher", OFFICIAL_CONF, "")
        if mconf.get("name", "lightgluestick") not in ("lightgluestick", "matchers.lightgluestick"):
            raise ValueError(f"conf['matcher']['name'] must be 'lightgluestick', got {mconf.get('name')!r}")
        mconf["name"] = "lightgluestick"
        if features != "superpoint" and mconf.get("weights") is None:
            mconf["weights"] = matcher_weights(None, features)  # the official release is a SuperPoint matcher
        self.conf = conf
        self.frontend = Frontend(**options)
        if min_length != self.frontend.line_detector.min_length:
            from .lines import LineDetector

            self.frontend.line_detector = LineDetector(method=method, max_lines=options["max_lines"],
                                                       min_length=float(min_length),
                                                       official_coordinates=self.frontend.official)
        self.extractor = self.frontend.extractor
        self.matcher = LightGlueStick(mconf)
        check_descriptor_dim(self.matcher.conf.input_dim, self.frontend.descriptor_dim, "the matcher weights",
                             f"{features} features", ": give matching conf['matcher']['weights']")

    def _apply(self, fn, *args, **kwargs):
        out = super()._apply(fn, *args, **kwargs)
        self.frontend.device = self.matcher.confidence_thresholds.device  # the front-end follows .to()
        return out

    def _image(self, data: Mapping[str, Any], i: int) -> torch.Tensor:
        view = data.get(f"view{i}")
        image = view.get("image") if isinstance(view, Mapping) else data.get(f"image{i}")
        if image is None:
            raise ValueError(f"missing key 'view{i}' with an 'image' ([1, C, H, W] in [0, 1]) in the pipeline input")
        if not isinstance(image, torch.Tensor) or not image.is_floating_point():
            raise TypeError(f"view{i}['image'] must be a float tensor [1, C, H, W] in [0, 1], got "
                            f"{type(image).__name__ if not isinstance(image, torch.Tensor) else image.dtype}")
        if image.dim() != 4 or image.shape[0] != 1 or image.shape[1] not in (1, 3):
            raise ValueError(f"view{i}['image'] must be [1, C, H, W] with C = 1 or 3 (batch size 1), got "
                             f"{list(image.shape)}")
        return image[0]

    @staticmethod
    def _wireframe_outputs(wf: Wireframe, i: int) -> dict[str, torch.Tensor]:
        n, lines = wf.num_nodes, wf.lines_junc_idx
        assoc = torch.eye(n, dtype=torch.bool, device=wf.nodes.device)
        if lines.numel():
            assoc[lines[:, 0], lines[:, 1]] = True
            assoc[lines[:, 1], lines[:, 0]] = True
        return {
            f"keypoints{i}": wf.nodes[None], f"keypoint_scores{i}": wf.node_scores[None],
            f"descriptors{i}": wf.node_descriptors[None], f"lines{i}": wf.lines[None],
            f"orig_lines{i}": wf.orig_lines[None], f"line_scores{i}": wf.line_scores[None],
            f"valid_lines{i}": torch.ones((1, wf.num_lines), dtype=torch.bool, device=wf.nodes.device),
            f"lines_junc_idx{i}": wf.lines_junc_idx[None],
            f"num_junctions{i}": torch.tensor([wf.num_junctions], dtype=torch.long, device=wf.nodes.device),
            f"pl_associativity{i}": assoc[None],
        }

    def forward(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """The wireframe keys of both views and the matcher outputs (module docstring) of ``data`` (not modified):
        ``{"view0": {"image": [1, C, H, W]}, "view1": {...}}``, float in [0, 1], gray or RGB (``image0`` /
        ``image1`` at the top level work too). A view's ``image_size`` ``[1, 2]`` (W, H), when given, goes to
        the matcher; without it the matcher normalises by the keypoints' extent, as the official pipeline."""
        if not isinstance(data, Mapping):
            raise TypeError(f"the pipeline input must be a dict, got {type(data).__name__}")
        wfs = [self.frontend.extract_prepared(self._image(data, i)) for i in (0, 1)]
        pred: dict[str, Any] = {**self._wireframe_outputs(wfs[0], 0), **self._wireframe_outputs(wfs[1], 1)}
        inputs = pair_inputs(wfs[0], wfs[1], with_image_size=False)
        for i in (0, 1):
            view = data.get(f"view{i}")
            if isinstance(view, Mapping) and view.get("image_size") is not None:
                inputs[f"view{i}"] = {"image_size": view["image_size"]}
        with torch.set_grad_enabled(self.training and torch.is_grad_enabled()):
            pred.update(self.matcher(inputs))
        return pred
