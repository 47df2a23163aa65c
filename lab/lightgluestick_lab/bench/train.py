"""``python -m lightgluestick_lab.bench train``: export seconds per pair and training-step seconds, with the
matcher's inference forward as the peer in the same run (see :mod:`lightgluestick_lab.train.timing`)."""

from __future__ import annotations


def main(argv=None) -> int:
    from ..train.timing import main as timing_main

    return int(timing_main(argv) or 0)
