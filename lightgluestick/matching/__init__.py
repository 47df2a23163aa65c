"""Matching stage: the LightGlueStick matcher network, its batching helpers and input checks.

* :class:`LightGlueStick` (:mod:`.lightgluestick`, blocks in :mod:`.layers`),
* :func:`pad_batch` / :func:`split_batch`: single pairs <-> one padded batch with
  ``keypoint_mask{i}`` ``[B, N]`` and ``line_mask{i}`` ``[B, L]`` (bool, ``True`` = real),
* :func:`validate_inputs` (:mod:`.validate`),
* checkpoint loading and conversion (:mod:`.checkpoints`).
"""

from __future__ import annotations

from .lightgluestick import LightGlueStick, LightGlueStickConfig, pad_batch, split_batch
from .validate import validate_inputs

__all__ = ["LightGlueStick", "LightGlueStickConfig", "pad_batch", "split_batch", "validate_inputs"]

try:  # written alongside the model; keep the model importable if it is absent
    from .checkpoints import (  # noqa: F401
        build_from_checkpoint,
        convert_lightglue,
        load_matcher,
        load_weights_into,
        read_checkpoint,
        save_checkpoint,
    )
except ImportError:  # pragma: no cover
    pass
else:
    __all__ += ["build_from_checkpoint", "convert_lightglue", "load_matcher", "load_weights_into", "read_checkpoint", "save_checkpoint"]
