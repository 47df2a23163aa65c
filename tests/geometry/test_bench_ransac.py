"""Smoke test of ``python -m lightgluestick.bench ransac`` (tiny sizes; no timing assertions)."""

from __future__ import annotations

import re

from lightgluestick.bench import ransac as bench


def test_bench_ransac_prints_a_table(capsys):
    assert bench.main(["--repeats", "2", "--points", "100", "--lines", "80", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    rows = [l for l in out.splitlines() if l.startswith("| ") and "method" not in l]
    assert len(rows) == 4
    assert rows[-1].startswith("| cv2 USAC_MAGSAC") and rows[-1].rstrip().endswith("| 1.0x |")
    # every row: median ms, p90 ms, median/max corner error, ratio
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split("|")]
        assert len(cells) == 6 and re.fullmatch(r"[0-9.]+x", cells[-1])
        assert float(cells[3]) < (5.0 if "lines only" in cells[0] else 1.0)  # all methods succeed


def test_problem_generator_is_seeded():
    import numpy as np

    a = bench.make_problem(np.random.default_rng(4), 50, 10, 0.5, 1.0)
    b = bench.make_problem(np.random.default_rng(4), 50, 10, 0.5, 1.0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
