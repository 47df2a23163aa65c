"""Hybrid point + line homography RANSAC: :func:`estimate_homography`.

An LO-MSAC over four minimal solvers (4 points, 3 points + 1 line, 1 point + 3 lines, 4 lines), following
the reference hybrid estimator (docs/reference.md §4, HE = rpautrat/homography_est) with the improvements
§4 asks for (Hartley normalisation, mixed solvers, LO on both types, a defined failure). By concern:

* :mod:`.problem`: the data of one problem, its residuals (maximum-likelihood, image-1 pixels, one
  threshold for points and lines), the MSAC cost, least squares and the final refinement;
* :mod:`.search`: minimal samples, solver choice, sample checks, local optimisation, the stopping rule;
* :mod:`.success`: the success rule (enough inliers beyond chance, a non-degenerate inlier set, a
  well-conditioned, orientation-preserving H). Otherwise ``H = None`` and ``info["reason"]`` says why.

``solver="opencv"`` runs ``cv2.findHomography`` (USAC_MAGSAC, points only) under the same inlier
definition and success rule; docs/results.md ("Hybrid RANSAC") compares the two.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .homography import denormalize, homography_is_degenerate, normalize_h, validate_pairs
from .problem import HomographyProblem
from .search import SOLVER_NAMES, SOLVERS, hybrid_search
from .success import DEFAULT_MIN_INLIERS, verify

__all__ = ["estimate_homography", "SOLVERS", "SOLVER_NAMES", "ESTIMATORS"]

#: values of ``estimate_homography(solver=...)``: "hybrid" (default: one estimator, residual and inlier
#: rule for points, lines and both, independent of the OpenCV build) or "opencv" (points only)
ESTIMATORS: tuple[str, ...] = ("hybrid", "opencv")


def _to_output(H: np.ndarray | None, info: dict, like: torch.Tensor | None):
    if like is None:
        return H, info
    dtype = like.dtype if like.dtype.is_floating_point else torch.float64
    Ht = None if H is None else torch.as_tensor(H, dtype=dtype, device=like.device)
    for key in ("point_inliers", "line_inliers"):
        info[key] = torch.as_tensor(info[key], device=like.device)
    return Ht, info


def estimate_homography(
    points0=None,
    points1=None,
    lines0=None,
    lines1=None,
    threshold: float = 2.0,
    seed: int | np.random.Generator | None = None,
    max_iters: int = 10000,
    min_iters: int = 100,
    confidence: float = 0.9999,
    refine: bool = True,
    batch_size: int = 256,
    lo_iters: int = 10,
    solvers: tuple[str, ...] | None = None,
    degeneracy_px: float | None = None,
    preemptive: int = 256,
    refine_scale: float = 1.5,
    min_inliers: int | None = None,
    allow_reflection: bool = False,
    solver: str = "hybrid",
) -> tuple[np.ndarray | torch.Tensor | None, dict]:
    """Robust homography from point and/or line-segment matches (hybrid LO-MSAC, see the module doc).

    ``H`` is returned (``info["success"]``) only when a model was found and passes the success rule of
    :mod:`.success` (enough inliers beyond chance, non-degenerate, a search long enough for that support,
    a well-conditioned, orientation-preserving H); otherwise ``H`` is None and ``info["reason"]`` names the
    first rule that failed. A passing model found before the confidence bound is reached has ``converged``
    False.

    Args:
        points0, points1: ``[N, 2]`` matched points (x, y) pixels in image 0 / image 1, or ``None``.
        lines0, lines1: ``[M, 2, 2]`` matched segments (endpoints) in image 0 / image 1, or ``None``;
            endpoint order does not matter and image-1 endpoints may slide along the line.
        threshold: inlier threshold ``tau`` in pixels of image 1: a point's transfer error, a line's
            ``sqrt(d1^2 + d2^2)`` (its image-1 endpoints to the mapped image-0 line) below ``tau``.
        seed: int / ``numpy.random.Generator`` / ``None``; the same seed gives the same result.
        max_iters, min_iters: most and fewest hypotheses (drawn in batches of ``batch_size``).
        confidence: stop once an all-inlier sample has been drawn with this probability.
        refine: final Levenberg-Marquardt on all inliers, kept only if the MSAC cost improves.
        refine_scale: the refinement uses the inliers at ``refine_scale * threshold`` and is judged at that
            threshold (1.0: the reference's rule; the default 1.5 avoids truncating the inlier noise).
        batch_size: hypotheses generated and scored at once.
        lo_iters: least-squares steps of each local optimisation (0 disables LO).
        solvers: subset of ``("4P", "3P1L", "1P3L", "4L")`` (default: all feasible; "2P2L" is refused:
            not a minimal configuration, see :mod:`.search`).
        degeneracy_px: a sample point within this distance of the line through two others is degenerate;
            also the least RMS spread of the final inliers around a line. Default ``threshold / 2``.
        preemptive: with more than twice this many correspondences, each batch is ranked on a random subset
            of this many and only its best ``max(16, batch_size / 8)`` are scored on all; 0: score all.
        min_inliers: the floor of the inlier count (default 8, at least 4).
        allow_reflection: accept orientation-reversing H (mirrored images).
        solver: ``"hybrid"`` (any mix of points and lines) or ``"opencv"`` (``cv2.findHomography`` with
            USAC_MAGSAC, points only; ``iterations`` 0 and ``converged`` None; ``seed`` an int or None;
            the search options do not apply).

    Returns:
        ``(H, info)``. ``H`` ``[3, 3]`` maps image 0 to image 1, ``H[2, 2] = 1`` (numpy float64; a tensor
        with the dtype/device of ``points0`` or ``lines0`` when they are tensors), or ``None`` on failure.
        ``info``: ``success``, ``reason`` (``""`` on success), ``point_inliers`` ``[N]`` and ``line_inliers``
        ``[M]`` bool (all False on failure), ``num_point_inliers``, ``num_line_inliers``,
        ``required_inliers``, ``iterations``, ``converged``, ``score`` (MSAC cost in pixels^2; ``inf`` on
        failure), ``solver_counts``, ``lo_runs``, ``refined``, ``degenerate_samples``, ``solver``.

    Raises:
        ValueError / TypeError: bad shapes, mismatched lengths, NaN/inf, bad parameters, ``solver="opencv"``
        with lines.
    """
    like = next((x for x in (points0, lines0, points1, lines1) if isinstance(x, torch.Tensor)), None)
    p0, p1, l0, l1 = validate_pairs(points0, points1, lines0, lines1)
    enabled, tol_px, min_inliers = _check_options(threshold, confidence, max_iters, min_iters, batch_size, lo_iters,
                                                  preemptive, min_inliers, allow_reflection, solver, solvers,
                                                  refine_scale, degeneracy_px)
    N, M = len(p0), len(l0)
    info = _initial_info(N, M, solver)
    if solver == "opencv":
        prob, Hn = _search_opencv(p0, p1, l0, l1, info, float(threshold), int(max_iters), float(confidence), seed)
        n_per_solver = np.array([int(max_iters), 0, 0, 0])  # OpenCV reports no count: bound by the most it may draw
    else:
        prob, Hn = None, None
        if N + M < 4:
            info["reason"] = f"fewer than 4 correspondences ({N} points + {M} lines)"
        else:
            rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
            prob = HomographyProblem(p0, p1, l0, l1, float(threshold))
            Hn = hybrid_search(prob, rng, info, enabled, tol_px, max_iters=max_iters, min_iters=min_iters,
                               confidence=confidence, batch_size=batch_size, lo_iters=lo_iters,
                               preemptive=preemptive, refine=refine, refine_scale=float(refine_scale))
        n_per_solver = np.array([info["solver_counts"][n] for n in SOLVER_NAMES])
    if Hn is None:
        return _to_output(None, info, like)
    H = _verified(prob, Hn, info, n_per_solver, min_inliers, tol_px, bool(allow_reflection), max_iters, confidence)
    return _to_output(H, info, like)


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.floating)) and not isinstance(v, bool)


def _is_count(v, lo: int) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= lo


def _check_options(threshold, confidence, max_iters, min_iters, batch_size, lo_iters, preemptive, min_inliers,
                   allow_reflection, solver, solvers, refine_scale, degeneracy_px) -> tuple[np.ndarray, float, int]:
    """Validate the options of :func:`estimate_homography` (ValueError / TypeError naming the first bad one).

    Returns:
        ``(enabled, tol_px, min_inliers)``: a bool mask over :data:`SOLVER_NAMES`, the degeneracy distance
        in pixels and the inlier floor.
    """
    if not (_is_number(threshold) and math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a positive finite number of pixels, got {threshold!r}")
    if not (_is_number(confidence) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    for name, v, lo in (("max_iters", max_iters, 1), ("min_iters", min_iters, 0), ("batch_size", batch_size, 1),
                        ("lo_iters", lo_iters, 0), ("preemptive", preemptive, 0)):
        if not _is_count(v, lo):
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if min_inliers is None:
        min_inliers = DEFAULT_MIN_INLIERS
    elif not _is_count(min_inliers, 4):
        raise ValueError(f"min_inliers must be an integer >= 4 (a homography has 8 degrees of freedom), "
                         f"got {min_inliers!r}")
    if not isinstance(allow_reflection, (bool, np.bool_)):
        raise TypeError(f"allow_reflection must be a bool, got {type(allow_reflection).__name__}")
    if not isinstance(solver, str) or solver not in ESTIMATORS:
        raise ValueError(f"solver must be one of {ESTIMATORS}, got {solver!r}")
    enabled = _enabled_solvers(solvers)
    if not (_is_number(refine_scale) and 1.0 <= refine_scale < math.inf):
        raise ValueError(f"refine_scale must be a finite number >= 1, got {refine_scale!r}")
    if degeneracy_px is not None and not (_is_number(degeneracy_px) and math.isfinite(degeneracy_px)
                                          and degeneracy_px >= 0):
        raise ValueError(f"degeneracy_px must be a finite number >= 0 or None, got {degeneracy_px!r}")
    tol_px = 0.5 * threshold if degeneracy_px is None else float(degeneracy_px)
    return enabled, tol_px, int(min_inliers)


def _enabled_solvers(solvers) -> np.ndarray:
    """``solvers`` (None: all; a name or a tuple of names) as a bool mask over :data:`SOLVER_NAMES`."""
    if solvers is None:
        return np.ones(len(SOLVERS), bool)
    if isinstance(solvers, str):
        solvers = (solvers,)
    if "2P2L" in solvers:
        raise ValueError("2P2L is not a minimal solver: 2 points + 2 lines give only 7 independent "
                         "constraints on H (see lightgluestick.geometry.search)")
    unknown = set(solvers) - set(SOLVER_NAMES)
    if unknown:
        raise ValueError(f"unknown solvers {sorted(unknown)}; choose among {SOLVER_NAMES}")
    return np.array([n in solvers for n in SOLVER_NAMES])


def _initial_info(N: int, M: int, solver: str) -> dict:
    """The ``info`` of a failure before any search: nothing inlying, cost ``inf``."""
    return {
        "success": False,
        "reason": "",
        "point_inliers": np.zeros(N, bool),
        "line_inliers": np.zeros(M, bool),
        "num_point_inliers": 0,
        "num_line_inliers": 0,
        "required_inliers": 0,
        "iterations": 0,
        "converged": False,
        "score": float("inf"),
        "solver_counts": {n: 0 for n in SOLVER_NAMES},
        "lo_runs": 0,
        "refined": False,
        "degenerate_samples": 0,
        "solver": solver,
    }


def _search_opencv(p0, p1, l0, l1, info: dict, threshold: float, max_iters: int, confidence: float, seed):
    """``solver="opencv"``: ``(problem, normalised H or None)``; a failure's reason goes into ``info``."""
    if len(l0):
        raise ValueError(f"solver='opencv' takes points only, got {len(l0)} line matches; lines need "
                         f"solver='hybrid'")
    if seed is not None and not isinstance(seed, (int, np.integer)):
        raise TypeError(f"solver='opencv' needs an int seed (OpenCV's generator state) or None, got "
                        f"{type(seed).__name__}")
    info["converged"] = None
    if len(p0) < 4:
        info["reason"] = f"fewer than 4 point matches ({len(p0)})"
        return None, None
    prob = HomographyProblem(p0, p1, l0, l1, threshold)
    Hn = _opencv_magsac(p0, p1, prob, threshold, max_iters, confidence, 0 if seed is None else int(seed))
    if Hn is None:
        info["reason"] = "OpenCV USAC_MAGSAC found no homography"
    return prob, Hn


def _verified(prob: HomographyProblem, Hn: np.ndarray, info: dict, n_per_solver: np.ndarray, min_inliers: int,
              tol_px: float, allow_reflection: bool, max_iters: int, confidence: float) -> np.ndarray | None:
    """The success rule on a found model: the pixel-space H on success (``info`` filled), else None with
    ``info["reason"]``."""
    inl_p, inl_l = prob.inliers(Hn)
    inl_l = inl_l & prob.line_ok
    reason, required = verify(prob, Hn, inl_p, inl_l, n_per_solver, min_inliers, tol_px,
                               allow_reflection, searched_out=info["converged"] is not True)
    info["required_inliers"] = required
    if reason and info["converged"] is not True:
        reason = (f"max iterations ({max_iters}) reached without a model reaching the confidence "
                  f"{confidence}: {reason}")
    if reason:
        info["reason"] = reason
        return None
    H = normalize_h(denormalize(Hn, prob.T0, prob.T1))
    if not np.isfinite(H).all():
        info["reason"] = "non-finite homography"
        return None
    info.update(
        success=True,
        point_inliers=inl_p,
        line_inliers=inl_l,
        score=float(prob.cost(Hn[None])[0] / prob.s1 ** 2),
        num_point_inliers=int(inl_p.sum()),
        num_line_inliers=int(inl_l.sum()),
    )
    return H


def _opencv_magsac(p0: np.ndarray, p1: np.ndarray, prob: HomographyProblem, threshold: float, max_iters: int,
                   confidence: float, seed: int) -> np.ndarray | None:
    """``cv2.findHomography`` with the USAC_MAGSAC preset (OpenCV's ``setParameters``: uniform sampling,
    MAGSAC++ score, sigma-consensus LO with 75-point samples and 15 iterations), through ``UsacParams``
    so that ``seed`` sets the generator state. Returns ``Hn`` in ``prob``'s normalised coordinates."""
    import cv2

    params = cv2.UsacParams()
    params.threshold = float(threshold)
    params.confidence = float(confidence)
    params.maxIterations = int(max_iters)
    params.sampler = cv2.SAMPLING_UNIFORM
    params.score = cv2.SCORE_METHOD_MAGSAC
    params.loMethod = cv2.LOCAL_OPTIM_SIGMA
    params.loSampleSize = 75
    params.loIterations = 15
    params.isParallel = False
    params.randomGeneratorState = int(seed) % (2 ** 31)
    try:
        H, _ = cv2.findHomography(np.ascontiguousarray(p0), np.ascontiguousarray(p1), params)
    except cv2.error:
        return None
    if H is None or H.shape != (3, 3) or not np.isfinite(H).all():
        return None
    Hn = prob.T1 @ H @ np.linalg.inv(prob.T0)
    Hn = Hn / np.linalg.norm(Hn)
    return None if homography_is_degenerate(Hn) else Hn
