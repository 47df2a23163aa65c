"""Optimiser and learning-rate schedule of the training loop (layer 6; docs/reference.md §1.2):
per-parameter lr factors (``lr_scaling``), the optimiser's parameter groups, the exponential lr rule."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import torch


def lr_factors(model: torch.nn.Module, rules: Sequence[Any]) -> dict[str, float]:
    """The lr factor of every named parameter under ``lr_scaling`` rules (first matching rule; 1 if none).

    Raises ``ValueError`` for a rule that matches no parameter (a typo must not silently train all)."""
    names = [n for n, _ in model.named_parameters()]
    out = {n: 1.0 for n in names}
    claimed = set()
    for i, (factor, pats) in enumerate(rules):
        hit = [n for n in names if n not in claimed and any(re.search(q, n) for q in pats)]
        if not hit:
            raise ValueError(f"lr_scaling[{i}] {pats!r} matches no parameter of the model "
                             f"(names look like {names[0]!r})")
        for n in hit:
            out[n] = float(factor)
        claimed.update(hit)
    return out


def param_groups(model: torch.nn.Module, factors: dict[str, float], lr: float) -> list[dict[str, Any]]:
    """Optimiser groups, one per non-zero factor in a fixed order (factor 1 first), frozen parameters left
    out; each group keeps its ``lr_factor`` so the schedule and checkpoints stay per group."""
    order = sorted({f for f in factors.values() if f > 0}, key=lambda f: (f != 1.0, -f))
    named = dict(model.named_parameters())
    groups = [{"params": [named[n] for n in named if factors[n] == f], "lr": lr * f, "lr_factor": f}
              for f in order]
    if not groups:
        raise ValueError("lr_scaling freezes every parameter: nothing to train")
    return groups


class ExpLR:
    """``factor(step) = gamma ** max(0, u - start + 1)``, ``u = step // steps_per_unit`` (§1.2 rule), times
    ``min(1, (step + 1) / warmup)`` when ``warmup > 0`` (a linear warm-up for a fresh optimiser).

    A picklable callable for :class:`torch.optim.lr_scheduler.LambdaLR` (its state travels in the
    scheduler's ``state_dict``).
    """

    def __init__(self, start: float, exp_div_10: float, steps_per_unit: float, enabled: bool = True,
                 warmup: int = 0):
        self.warmup = int(warmup)
        self.start = float(start)
        self.exp_div_10 = float(exp_div_10)
        self.steps_per_unit = max(float(steps_per_unit), 1.0)
        self.enabled = bool(enabled)

    def __call__(self, step: int) -> float:
        warm = min(1.0, (step + 1) / self.warmup) if getattr(self, "warmup", 0) > 0 else 1.0
        if not self.enabled:
            return warm
        u = math.floor(step / self.steps_per_unit)
        return warm * 10.0 ** (-max(0.0, u - self.start + 1) / self.exp_div_10)


__all__ = ["lr_factors", "param_groups", "ExpLR"]
