"""Matching stage: the LightGlueStick matcher network, its batching helpers and input checks."""

from __future__ import annotations

from .lightgluestick import LightGlueStick, LightGlueStickConfig, pad_batch, split_batch
from .validate import validate_inputs

__all__ = ["LightGlueStick", "LightGlueStickConfig", "pad_batch", "split_batch", "validate_inputs"]
