"""The detector-comparison benchmark's pieces (the table itself is produced by
``python -m lightgluestick_lab.bench lines``)."""

from __future__ import annotations

import numpy as np

from lightgluestick_lab.bench.lines import agreement, image_sets


def test_agreement_either_direction_and_tolerance():
    ref = np.array([[[0, 0], [10, 0]], [[5, 5], [5, 20]]], np.float32)
    a = np.array([
        [[10, 0.5], [0, 0.5]],     # reversed, 0.5 px off: agrees
        [[5.9, 5], [5.9, 20]],     # 0.9 px: agrees
        [[5, 5], [5, 21.5]],       # one endpoint 1.5 px off: does not
        [[50, 50], [60, 60]],      # nowhere near
    ], np.float32)
    assert agreement(a, ref) == 0.5
    assert agreement(a, ref, tol=2.0) == 0.75
    assert agreement(a, ref[:0]) == 0.0
    assert np.isnan(agreement(a[:0], ref))


def test_image_sets(tmp_path):
    for rel in ["oxford_affine/boat/img1.png", "oxford_affine/boat/img2.png", "oxford_affine/boat/H1to2p",
                "line_matching_benchmark/drawer/1.png", "line_matching_benchmark/drawer/2.jpg",
                "line_matching_benchmark/drawer/ed1.txt"]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    sets = image_sets(tmp_path)
    assert [p.name for p in sets["oxford_affine"]] == ["img1.png", "img2.png"]
    assert [p.name for p in sets["line_matching_benchmark"]] == ["1.png", "2.jpg"]
    assert image_sets(tmp_path / "nothing") == {}
