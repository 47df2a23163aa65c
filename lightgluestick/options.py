"""The command-line options several commands (of the product and the lab) take, each declared once (name,
type from :mod:`lightgluestick.argtypes`, help), so ``--max-keypoints -1`` means the same everywhere. Each
``add_*`` takes a parser or an argument group and the default the caller reads from its own configuration;
:data:`PIPELINE_DEFAULT`: the default of an option that overrides a pipeline setting only when given.
"""

from __future__ import annotations

from typing import Any

from .argtypes import confidence_arg, count_arg, limit_arg, rotations_arg
from .weights import FEATURE_TYPES

#: the line detectors of the front-end (``FrontendConfig.lines``)
LINE_DETECTORS = ("opencv", "pytlsd")
#: the precisions of the matcher and the extractor (``FrontendConfig.precision``)
PRECISIONS = ("fp32", "fp16", "bf16", "auto")


class _PipelineDefault:
    """The default of an option that leaves the pipeline's own setting alone unless given."""

    def __repr__(self) -> str:
        return "the pipeline's"

    __str__ = __repr__


#: default of an override: the value is not passed on, the pipeline keeps its default
PIPELINE_DEFAULT: Any = _PipelineDefault()


def add_features(p: Any, default: str = "aliked") -> None:
    p.add_argument("--features", default=default, choices=list(FEATURE_TYPES), help="point features")


def add_superpoint_weights(p: Any) -> None:
    p.add_argument("--superpoint-weights", default=None, help="SuperPoint weights path (features=superpoint only)")


def add_lines(p: Any, default: str = "opencv") -> None:
    p.add_argument("--lines", default=default, choices=list(LINE_DETECTORS), help="line detector")


def add_max_keypoints(p: Any, default: Any) -> None:
    p.add_argument("--max-keypoints", type=limit_arg("--max-keypoints"), default=default,
                   help="keypoints per image: -1 no limit, 0 none (junctions only)")


def add_max_lines(p: Any, default: Any) -> None:
    p.add_argument("--max-lines", type=limit_arg("--max-lines"), default=default,
                   help="segments per image: -1 no limit, 0 none (points only)")


def add_resize(p: Any, default: Any) -> None:
    p.add_argument("--resize", type=count_arg("--resize", 0), default=default,
                   help="downscale so that the longer side is at most N px (0 or None: full size)")


def add_device(p: Any, default: Any = None, more: str = "") -> None:
    """``--device``; ``more``: what the command adds to the help's None case (e.g. its rule under torchrun)."""
    p.add_argument("--device", default=default, help=f"cpu, cuda, cuda:1, ... (None: cuda if available{more})")


def add_precision(p: Any, default: str, choices=PRECISIONS) -> None:
    help_text = "matcher and extractor precision"
    if "auto" in choices:
        help_text += "; auto: fp16 on CUDA, bf16 on a CPU only where it is faster, else fp32"
    p.add_argument("--precision", default=default, choices=list(choices), help=help_text)


def add_weights(p: Any, what: str = "matcher checkpoint") -> None:
    p.add_argument("--weights", default=None,
                   help=f"{what}: registry name or path (None: the shipped default for the features)")


def add_depth_confidence(p: Any, default: Any = None, none: str = "the checkpoint's stored value") -> None:
    p.add_argument("--depth-confidence", type=confidence_arg("--depth-confidence"), default=default,
                   help=f"early exit: -1 off, e.g. 0.95 (None: {none})")


def add_width_confidence(p: Any, default: Any = None, none: str = "the checkpoint's stored value") -> None:
    p.add_argument("--width-confidence", type=confidence_arg("--width-confidence"), default=default,
                   help=f"point pruning: -1 off, e.g. 0.99 (None: {none})")


def add_num_workers(p: Any, default: int = 2) -> None:
    p.add_argument("--num-workers", type=count_arg("--num-workers", 0), default=default,
                   help="DataLoader processes that decode the images (0: none)")


def add_frontend_options(p: Any, config: Any, num_workers: bool = False) -> None:
    """The front-end options (``--features`` ... ``--device``), defaults from ``config`` (a ``FrontendConfig``)."""
    add_features(p, config.features)
    add_superpoint_weights(p)
    add_lines(p, config.lines)
    add_max_keypoints(p, config.max_keypoints)
    add_max_lines(p, config.max_lines)
    add_resize(p, config.resize)
    add_device(p, config.device)
    if num_workers:
        add_num_workers(p)


def add_rotations(p: Any, what: str) -> None:
    """``--rotations`` of ``match``, ``extract``, ``match-pairs`` and ``reconstruct`` (one declaration);
    ``what``: the sentence of the help that says what the command does with the turns."""
    p.add_argument("--rotations", type=rotations_arg(), default=None, metavar="0,90,180,270|all",
                   help=f"counter-clockwise quarter turns in degrees ('all': the four): {what}")


def given(value: Any) -> bool:
    """Whether an option whose default is :data:`PIPELINE_DEFAULT` was given."""
    return value is not PIPELINE_DEFAULT


__all__ = ["PIPELINE_DEFAULT", "LINE_DETECTORS", "PRECISIONS", "add_features", "add_superpoint_weights", "add_lines",
           "add_max_keypoints", "add_max_lines", "add_resize", "add_device", "add_precision", "add_weights",
           "add_depth_confidence", "add_width_confidence", "add_num_workers", "add_frontend_options", "given"]
