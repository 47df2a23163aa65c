"""Smoke test of ``python -m lightgluestick_lab.bench ransac`` (tiny sizes; no timing assertions) and of its
least-squares oracle."""

from __future__ import annotations

import re

import numpy as np

from lightgluestick.geometry import corner_error
from lightgluestick_lab.bench import ransac as bench


def test_bench_ransac_prints_a_table(capsys):
    assert bench.main(["--repeats", "2", "--points", "100", "--lines", "80", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and "method" not in line]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    # per input: the oracle first, then ours; on points also solver="opencv" and the direct cv2 call
    assert [(c[0].split(":")[0], c[1]) for c in cells] == [
        ("oracle", "points + lines"), ("ours (hybrid)", "points + lines"),
        ("oracle", "points only"), ("ours (hybrid)", "points only"), ('ours, solver="opencv"', "points only"),
        ("cv2.findHomography USAC_MAGSAC", "points only"),
        ("oracle", "lines only"), ("ours (hybrid)", "lines only")]
    for c in cells:
        # method, input, median ms, p90 ms, median/max corner error, fails, 2 error ratios, time ratio
        assert len(c) == 10
        assert float(c[4]) < (5.0 if c[1] == "lines only" else 1.0) and c[6] == "0"  # all methods succeed
        if c[0].startswith("oracle"):
            assert c[2] == c[3] == c[9] == "–" and c[7] == c[8] == "1.00"
        else:
            assert re.fullmatch(r"[0-9.]+x", c[9]) and 0.3 < float(c[7]) < 3.0 and 0.3 < float(c[8]) < 3.0
    assert cells[5][9] == "1.0x"  # the time reference


def test_problem_generator_is_seeded_and_keeps_its_draws():
    a = bench.make_problem(np.random.default_rng(4), 50, 10, 0.5, 1.0)
    b = bench.make_problem(np.random.default_rng(4), 50, 10, 0.5, 1.0, with_masks=True)
    for x, y in zip(a, b, strict=False):
        np.testing.assert_array_equal(x, y)
    pin, lin = b[5], b[6]
    assert pin.sum() == 25 and lin.sum() == 5 and not pin[:25].any()
    c = bench.make_problem(np.random.default_rng(4), 50, 10, 0.5, 1.0, noise0=0.5)
    np.testing.assert_array_equal(a[2], c[2])  # image-0 noise is drawn last
    assert np.abs(a[1] - c[1]).max() > 0
    # partial detections: inlier image-1 segments are pieces of 25-50 % of the mapped segment
    H, p0, p1, l0, l1, pin, lin = bench.make_problem(np.random.default_rng(4), 0, 40, 0.5, 0.0,
                                                     partial=(0.25, 0.5), with_masks=True)
    m = bench._apply(H, l0[lin])
    share = np.linalg.norm(l1[lin, 1] - l1[lin, 0], axis=1) / np.linalg.norm(m[:, 1] - m[:, 0], axis=1)
    assert (share >= 0.25 - 1e-9).all() and (share <= 0.5 + 1e-9).all()
    from lightgluestick.geometry.homography import line_endpoint_error

    assert np.abs(line_endpoint_error(H, l0[lin], l1[lin])).max() < 1e-6  # on the mapped line (no noise)


def test_oracle_is_the_least_squares_fit_on_the_inliers():
    """Exact data: the oracle returns the true H; noisy data: it beats a fit started elsewhere and
    scores the true inliers only (outliers passed in would ruin it)."""
    rng = np.random.default_rng(0)
    H, p0, p1, l0, l1, pin, lin = bench.make_problem(rng, 60, 40, 0.0, 0.0, with_masks=True)
    np.testing.assert_allclose(bench.least_squares_oracle(H, p0, p1, l0, l1), H, atol=1e-9)
    H, p0, p1, l0, l1, pin, lin = bench.make_problem(rng, 200, 80, 0.5, 1.0, with_masks=True)
    Ho = bench.least_squares_oracle(H, p0[pin], p1[pin], l0[lin], l1[lin])
    assert corner_error(Ho, H, (bench.W, bench.HH)) < 1.5
    Hl = bench.least_squares_oracle(H, p0[:0], p1[:0], l0[lin], l1[lin])  # lines only
    assert corner_error(Hl, H, (bench.W, bench.HH)) < 3.0
    Hbad = bench.least_squares_oracle(H, p0, p1, l0, l1)  # outliers included
    assert corner_error(Hbad, H, (bench.W, bench.HH)) > 5 * corner_error(Ho, H, (bench.W, bench.HH))
