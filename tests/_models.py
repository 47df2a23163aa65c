"""Matchers for tests that need an active line path.

The default weights ("LightGlue on endpoints") carry a zero ALMP update, so the line graph changes no
value; :func:`active_line_path` adds a fixed, seeded perturbation to every layer's ALMP output projection
so that tests of the line path (batching, pruning, ONNX, dtype) exercise it with the default trunk.
"""

from __future__ import annotations

import torch

from lightgluestick.matching import LightGlueStick


def active_line_path(seed: int = 0, scale: float = 0.02, **conf) -> LightGlueStick:
    """The default ALIKED matcher with a non-zero ALMP update in every layer (eval mode, float32).

    Args:
        seed: seed of the perturbation (the same seed gives the same weights).
        scale: standard deviation of the added values.
        **conf: matcher options (``depth_confidence``, ``width_confidence``, ...).
    """
    model = LightGlueStick(features="aliked", **conf).eval()
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for layer in model.transformers:
            out = layer.line_layer.ffn[-1]
            out.weight.add_(torch.randn(out.weight.shape, generator=gen) * scale)
    return model
