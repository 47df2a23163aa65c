"""argparse value types shared by every command: one rule and one message per kind of count."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def count_arg(name: str, low: int = 0) -> Callable[[str], int]:
    """An integer ``>= low`` (``low`` 0 or 1): ``--resize 0`` / ``--num-workers 0``, ``--layers 1`` ..."""
    what = "a positive integer" if low == 1 else ("a non-negative integer" if low == 0 else f"an integer >= {low}")

    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {s!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {v}")
        return v
    return parse


def limit_arg(name: str) -> Callable[[str], int | None]:
    """``--max-keypoints`` / ``--max-lines``: -1 = no limit (None), 0 = none, N = at most N."""
    def parse(s: str) -> int | None:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < -1:
            raise argparse.ArgumentTypeError(f"{name} must be -1 (no limit), 0 (none) or a positive count, got {v}")
        return None if v == -1 else v
    return parse


def confidence_arg(name: str) -> Callable[[str], float]:
    """argparse type: an early-exit / pruning confidence, ``-1`` (off) or a number in ``(0, 1]``."""

    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None
        if not (v == -1 or 0 < v <= 1):
            raise argparse.ArgumentTypeError(f"{name} must be -1 (off) or in (0, 1], got {v}")
        return v

    return parse


def rotations_arg() -> Callable[[str], tuple]:
    """argparse type of ``--rotations``: quarter turns in degrees, ``0,90,180,270``, or ``all`` (the four);
    distinct multiples of 90 in [0, 360) (:func:`lightgluestick.rotation.parse_rotations`)."""

    def parse(s: str) -> tuple:
        from .rotation import parse_rotations

        try:
            return parse_rotations(s)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


__all__ = ["count_arg", "limit_arg", "confidence_arg", "rotations_arg"]
