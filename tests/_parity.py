"""Comparison rules for parity with fixtures made on another machine.

The fixtures were made on one CPU (AVX-512, 2 threads); the suite must pass on any x86-64 CPU, with
or without AVX-512. Convolutions, matrix products and other reductions may sum in a different
order there (differences of about 1e-7), which is enough to reorder or swap keypoints whose
scores tie within floating-point noise. So:

* bitwise only for what is exact on any CPU: segment geometry from the line detector (integer and
  double code, no vectorised float reductions), junctions (means of two or so float32 endpoints, exact
  IEEE arithmetic), index tensors derived from them;
* detected keypoints are compared as **matched sets**: nearest neighbour within ``tol_px``, at least
  ``min_fraction`` of the fixture's points found; each fixture point not found is allowed only where its
  score ties (within ``score_tie``) with a point the other side has and the fixture lacks, or with the
  weakest kept score (the top-k cut);
* descriptors and scores of matched points within a stated tolerance.
"""

from __future__ import annotations

import torch


def match_point_sets(ours: torch.Tensor, ref: torch.Tensor, tol_px: float = 1e-3):
    """For each ``ref`` row ``[M, 2]``, the index of its nearest ``ours`` row ``[N, 2]`` and whether it is
    within ``tol_px``. Returns ``(j [M], found [M] bool)``."""
    if len(ours) == 0 or len(ref) == 0:
        return torch.zeros(len(ref), dtype=torch.long), torch.zeros(len(ref), dtype=torch.bool)
    d = torch.cdist(ref.double(), ours.double())
    dist, j = d.min(1)
    return j, dist <= tol_px


def assert_same_point_set(ours: torch.Tensor, ref: torch.Tensor,
                          ours_scores: torch.Tensor | None = None, ref_scores: torch.Tensor | None = None,
                          ours_desc: torch.Tensor | None = None, ref_desc: torch.Tensor | None = None,
                          tol_px: float = 1e-3, min_fraction: float = 0.99, score_tie: float = 1e-5,
                          score_atol: float = 1e-5, desc_atol: float = 1e-5) -> torch.Tensor:
    """Assert that two keypoint sets ``[N, 2]`` / ``[M, 2]`` agree under the rules of this module.

    Returns the index map ``j [M]`` (``ours[j[m]]`` is the partner of ``ref[m]``, valid where found)."""
    j, found = match_point_sets(ours, ref, tol_px)
    frac = float(found.float().mean()) if len(ref) else 1.0
    assert frac >= min_fraction, f"only {frac:.4f} of the fixture's points found within {tol_px} px"
    assert abs(len(ours) - len(ref)) <= max(1, int((1 - min_fraction) * len(ref)) + 1), (len(ours), len(ref))
    if ours_scores is not None and ref_scores is not None and bool(found.any()):
        torch.testing.assert_close(ours_scores[j[found]], ref_scores[found], atol=score_atol, rtol=0)
    if ours_desc is not None and ref_desc is not None and bool(found.any()):
        torch.testing.assert_close(ours_desc[j[found]], ref_desc[found], atol=desc_atol, rtol=0)
    missing = (~found).nonzero()[:, 0]
    if len(missing) and ref_scores is not None:
        assert ours_scores is not None
        jb, back = match_point_sets(ref, ours, tol_px)
        extra_scores = ours_scores[~back]  # ours and not in the fixture
        cut = float(ref_scores.min())
        for m in missing.tolist():
            s = float(ref_scores[m])
            tie = bool(((extra_scores - s).abs() <= score_tie).any()) or abs(s - cut) <= score_tie
            assert tie, f"fixture point {ref[m].tolist()} (score {s}) missing and its score ties with none"
    return j
