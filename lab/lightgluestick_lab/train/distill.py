"""The frozen teacher of the distillation term.

The teacher is the initialisation network (``cfg.init``, e.g. LightGlue-ALIKED converted to "LightGlue
on endpoints"), frozen, in eval mode, run **without lines** and without gradient on the student's batch:
its point path is then LightGlue's own (``test_frozen_lightglue_layers_without_lines_equal_lightglue``).
:func:`lightgluestick_lab.train.loss.distillation_loss` compares the student's per-layer point
log-assignments with the teacher's.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

__all__ = ["LINE_KEYS", "without_lines", "Teacher"]

#: batch keys of the lines (dropped for the teacher; the nodes, junctions included, stay)
LINE_KEYS = tuple(f"{k}{i}" for k in ("lines", "lines_junc_idx", "line_scores", "line_mask") for i in (0, 1))


def without_lines(batch: Mapping[str, Any]) -> dict[str, Any]:
    """A shallow copy of ``batch`` without its line keys (:data:`LINE_KEYS`): the matcher then sees
    ``L = 0`` lines per image (no ALMP messages, empty line assignment). Tensors are shared, not copied."""
    return {k: v for k, v in batch.items() if k not in LINE_KEYS}


class Teacher:
    """A frozen copy of the initialisation network.

    Args:
        model: the network (taken over: set to eval mode, its parameters frozen); the loop passes a copy
            of the student made before the first step and before a resume, i.e. exactly ``init``.

    Calling it on a batch returns the teacher's forward with ``return_all_layers=True`` on
    :func:`without_lines` of the batch, under ``torch.no_grad``: ``all_log_assignment`` is
    ``n_layers`` x ``[B, N0 + 1, N1 + 1]``, as the student's.
    """

    def __init__(self, model: nn.Module):
        if not isinstance(model, nn.Module):
            raise TypeError(f"the teacher must be a torch module, got {type(model).__name__}")
        self.model = model.eval()
        for prm in self.model.parameters():
            prm.requires_grad_(False)

    def to(self, device: torch.device) -> Teacher:
        self.model.to(device)
        return self

    @torch.no_grad()
    def __call__(self, batch: Mapping[str, Any]) -> dict[str, Any]:
        self.model.eval()
        return self.model(without_lines(batch), return_all_layers=True)
