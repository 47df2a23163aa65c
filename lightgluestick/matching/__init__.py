"""Matching stage: the LightGlueStick matcher network, its batching helpers and input checks.

* :class:`LightGlueStick` (:mod:`.lightgluestick`, blocks in :mod:`.layers`),
* :func:`pad_batch` / :func:`split_batch`: single pairs <-> one padded batch with
  ``keypoint_mask{i}`` ``[B, N]`` and ``line_mask{i}`` ``[B, L]`` (bool, ``True`` = real),
* :func:`validate_inputs` (:mod:`.validate`),
* checkpoint formats, reading, checks and saving (:mod:`.checkpoints`); building a model from a
  checkpoint (:func:`load_matcher`, :func:`build_from_checkpoint`, :func:`convert_lightglue`: beside the model).
"""

from __future__ import annotations

from .checkpoints import load_weights_into, read_checkpoint, save_checkpoint
from .lightgluestick import (LightGlueStick, LightGlueStickConfig, build_from_checkpoint, convert_lightglue,
                             load_matcher, pad_batch, split_batch)
from .validate import validate_inputs

__all__ = ["LightGlueStick", "LightGlueStickConfig", "pad_batch", "split_batch", "validate_inputs",
           "build_from_checkpoint", "convert_lightglue", "load_matcher", "load_weights_into", "read_checkpoint",
           "save_checkpoint"]
