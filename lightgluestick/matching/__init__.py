"""Matching stage: the LightGlueStick matcher network, its batching helpers and input checks.

* :class:`LightGlueStick` (:mod:`.lightgluestick`, blocks in :mod:`.layers`),
* :func:`pad_batch` / :func:`split_batch`: single pairs <-> one padded batch with
  ``keypoint_mask{i}`` ``[B, N]`` and ``line_mask{i}`` ``[B, L]`` (bool, ``True`` = real),
* :func:`validate_inputs` (:mod:`.validate`),
* checkpoint formats, reading, checks and saving (:mod:`.checkpoints`); the model reads any of them
  (``LightGlueStick(weights=...)``); :func:`convert_lightglue` writes a LightGlue file in our format.
"""

from __future__ import annotations

from .checkpoints import load_weights_into, read_checkpoint, save_checkpoint
from .lightgluestick import FEATURE_DIMS, LightGlueStick, LightGlueStickConfig, convert_lightglue, pad_batch, split_batch
from .validate import check_descriptor_dim, validate_inputs

__all__ = ["LightGlueStick", "LightGlueStickConfig", "FEATURE_DIMS", "pad_batch", "split_batch", "validate_inputs",
           "check_descriptor_dim",
           "convert_lightglue", "load_weights_into", "read_checkpoint", "save_checkpoint"]
