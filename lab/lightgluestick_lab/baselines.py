"""Baseline matchers behind the interface of :class:`lightgluestick.matching.LightGlueStick`.

Each baseline takes the official matcher input dictionary (batch size 1, see
``../shared/fixtures/lightgluestick_parity/README.md`` and :func:`lightgluestick.types.pair_inputs`):
``keypoints{i}`` ``[1, N, 2]`` (the ``J`` junctions first), ``descriptors{i}`` ``[1, N, D]``,
``lines{i}`` ``[1, L, 2, 2]``, ``lines_junc_idx{i}`` ``[1, L, 2]`` (node index of each endpoint),
``view{i}`` = ``{"image_size": [1, 2]}`` ``(W, H)``, and returns

* ``matches0`` ``[1, N0]`` / ``matches1`` ``[1, N1]`` int64 (-1 = unmatched), ``matching_scores0/1``
  in [0, 1] (0 for a non-mutual entry),
* ``line_matches0`` ``[1, L0]`` / ``line_matches1`` ``[1, L1]``, ``line_matching_scores0/1``,

so that a benchmark runs every method on identical detections. Tensors in, tensors out, device and
dtype of the inputs; the inputs are never modified. :class:`LBD` is the exception that also reads
the two images (it describes image patches along the segments).

Baselines (names of :data:`BASELINES`):

``"lg-endpoints"`` — :class:`LightGlueEndpoints`
    kornia's :class:`~kornia.feature.LightGlue` with the LightGlue weights of the same features,
    run on all nodes (junctions + keypoints) → point matches. Lines, "best association of
    endpoint pairs as in GlueStick" (paper; the exact recipe is not released, docs/reference.md §5.5):
    from the point assignment probabilities ``P = exp(log_assignment[:N, :M])`` gather the
    four endpoint-pair probabilities ``[L0, 2, L1, 2]`` through ``lines_junc_idx``, take
    ``0.5 * max(P00 + P11, P01 + P10)`` (endpoint-order agnostic, the same pairing as the GlueStick
    and LightGlueStick line heads, LGS ``#L349-393``), then mutual nearest neighbour on that
    ``[L0, L1]`` matrix and ``line_threshold`` (default 0.1, LightGlue's ``filter_threshold``).
    A line score is thus the mean probability of its two endpoint matches: a line with only one
    endpoint matched with probability p scores p / 2.
``"lightglue"`` — :class:`LightGlueEndpoints` with ``points_only=True``
    the same network on the plain keypoints only (the junction nodes get -1); no line matches.
``"nn"`` — :class:`NearestNeighbour`
    mutual nearest neighbour on the cosine similarity of the descriptors (optional minimum
    similarity and Lowe ratio). Lines: the endpoint similarities paired as above
    (``0.5 * max(s00 + s11, s01 + s10)``), mutual nearest neighbour, optional minimum similarity.
    Scores are ``(1 + cos) / 2``.
``"lbd"`` — :class:`LBD`
    OpenCV's binary LBD descriptor (``cv2.line_descriptor.BinaryDescriptor``, opencv-contrib) of
    the *given* segments (``orig_lines{i}`` when present, else ``lines{i}``), Hamming brute force
    with cross-check; score ``1 - d / 256``. Python can build ``KeyLine`` objects from given
    segments: the descriptor reads only the endpoints, ``angle`` (the direction from the first to
    the second endpoint), ``numOfPixels`` (the support length, set to the rounded segment length),
    ``octave`` (0) and ``class_id`` (the row); this was checked bitwise against the descriptors of
    ``BinaryDescriptor.detect`` keylines. The LBD of a segment depends on its endpoint order (the
    direction fixes which side is which): LSD orients its segments by the gradient, EDLines does
    not, so the endpoints are first put in gradient order (:func:`orient_by_gradient`, a no-op for
    the package's LSD segments). Single octave (no scale pyramid): a multi-octave variant (minimum
    Hamming distance over octave pairs) matches worse on line_matching_benchmark.
    No point matches.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

Tensor = torch.Tensor


# ----------------------------------------------------------------------------- shared helpers
def _view_size(data: dict[str, Any], i: int, kpts: Tensor) -> Tensor:
    """``[B, 2]`` (W, H) from ``view{i}["image_size"]``, else ``1 + max(kpts) - min(kpts)`` (as LGS does)."""
    view = data.get(f"view{i}", {}) or {}
    size = view.get("image_size") if isinstance(view, dict) else None
    if size is not None:
        size = torch.as_tensor(size, device=kpts.device, dtype=kpts.dtype).reshape(-1, 2)
        if size.shape[0] != kpts.shape[0] or not bool((size > 0).all()):
            raise ValueError(f"view{i}['image_size'] must be [B, 2] positive (W, H), got {tuple(size.shape)}")
        return size
    if kpts.shape[1] == 0:
        return torch.ones(kpts.shape[0], 2, device=kpts.device, dtype=kpts.dtype)
    return 1 + kpts.amax(1) - kpts.amin(1).clamp(max=0)


def check_inputs(data: dict[str, Any], need_descriptors: bool = True) -> None:
    """Validate the matcher input dictionary (batch size 1); raise ValueError/TypeError naming the key."""
    if not isinstance(data, dict):
        raise TypeError(f"matcher input must be a dict, got {type(data).__name__}")
    for i in (0, 1):
        k = data.get(f"keypoints{i}")
        if not torch.is_tensor(k) or k.ndim != 3 or k.shape[-1] != 2:
            raise ValueError(f"keypoints{i} must be a tensor [1, N, 2], got "
                             f"{tuple(k.shape) if torch.is_tensor(k) else type(k).__name__}")
        if k.shape[0] != 1:
            raise ValueError(f"baselines take batch size 1, keypoints{i} has batch {k.shape[0]}")
        if not torch.isfinite(k).all():
            raise ValueError(f"keypoints{i} has non-finite values")
        if need_descriptors:
            d = data.get(f"descriptors{i}")
            if not torch.is_tensor(d) or d.ndim != 3 or d.shape[:2] != k.shape[:2]:
                raise ValueError(f"descriptors{i} must be a tensor [1, N, D] with N = {k.shape[1]}, got "
                                 f"{tuple(d.shape) if torch.is_tensor(d) else type(d).__name__}")
        lines = data.get(f"lines{i}")
        idx = data.get(f"lines_junc_idx{i}")
        if lines is None and idx is None:
            continue
        if not torch.is_tensor(lines) or lines.ndim != 4 or lines.shape[0] != 1 or lines.shape[2:] != (2, 2):
            raise ValueError(f"lines{i} must be a tensor [1, L, 2, 2]")
        if not torch.is_tensor(idx) or idx.shape != lines.shape[:3]:
            raise ValueError(f"lines_junc_idx{i} must be a tensor [1, L, 2] matching lines{i}")
        if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= k.shape[1]):
            raise ValueError(f"lines_junc_idx{i} indexes outside the {k.shape[1]} nodes of keypoints{i}")


def mutual_nn(scores: Tensor, threshold: float | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Mutual nearest neighbours of a score matrix (higher = better).

    Args:
        scores: ``[B, N, M]``.
        threshold: a mutual pair is kept only if its score is ``> threshold`` (None: all mutual pairs).

    Returns:
        ``m0 [B, N]``, ``m1 [B, M]`` int64 (-1 = none), ``s0 [B, N]``, ``s1 [B, M]``: the score of
        the mutual pair (0 where not mutual), as LightGlue's ``filter_matches`` does.
    """
    b, n, m = scores.shape
    dev = scores.device
    if n == 0 or m == 0:
        return (torch.full((b, n), -1, dtype=torch.long, device=dev), torch.full((b, m), -1, dtype=torch.long, device=dev),
                scores.new_zeros(b, n), scores.new_zeros(b, m))
    max0, max1 = scores.max(2), scores.max(1)
    m0, m1 = max0.indices, max1.indices
    mutual0 = torch.arange(n, device=dev)[None] == m1.gather(1, m0)
    mutual1 = torch.arange(m, device=dev)[None] == m0.gather(1, m1)
    zero = scores.new_zeros(())
    s0 = torch.where(mutual0, max0.values, zero)
    s1 = torch.where(mutual1, s0.gather(1, m1), zero)
    valid0 = mutual0 if threshold is None else mutual0 & (s0 > threshold)
    valid1 = mutual1 & valid0.gather(1, m1)
    return torch.where(valid0, m0, -1), torch.where(valid1, m1, -1), s0, s1


def endpoint_line_scores(node_scores: Tensor, idx0: Tensor, idx1: Tensor) -> Tensor:
    """Line-to-line scores from endpoint-to-endpoint scores, endpoint-order agnostic.

    Args:
        node_scores: ``[B, N, M]`` score of node i of image 0 against node j of image 1.
        idx0: ``[B, L0, 2]`` int64 node index of each endpoint of the lines of image 0.
        idx1: ``[B, L1, 2]`` the same for image 1.

    Returns:
        ``[B, L0, L1]`` = ``0.5 * max(s00 + s11, s01 + s10)`` where ``s_ef`` is the score of
        endpoint e of line l0 against endpoint f of line l1 (GlueStick pairing, docs/reference.md §5.5).
    """
    b, n, m = node_scores.shape
    l0, l1 = idx0.shape[1], idx1.shape[1]
    if l0 == 0 or l1 == 0:
        return node_scores.new_zeros(b, l0, l1)
    rows = torch.gather(node_scores, 1, idx0.reshape(b, 2 * l0, 1).expand(-1, -1, m))  # [B, 2L0, M]
    s = torch.gather(rows, 2, idx1.reshape(b, 1, 2 * l1).expand(-1, 2 * l0, -1))  # [B, 2L0, 2L1]
    s = s.reshape(b, l0, 2, l1, 2)
    same = s[:, :, 0, :, 0] + s[:, :, 1, :, 1]
    swap = s[:, :, 0, :, 1] + s[:, :, 1, :, 0]
    return 0.5 * torch.maximum(same, swap)


def _line_outputs(b: int, l0: int, l1: int, ref: Tensor) -> dict[str, Tensor]:
    dev = ref.device
    return {
        "line_matches0": torch.full((b, l0), -1, dtype=torch.long, device=dev),
        "line_matches1": torch.full((b, l1), -1, dtype=torch.long, device=dev),
        "line_matching_scores0": ref.new_zeros(b, l0),
        "line_matching_scores1": ref.new_zeros(b, l1),
    }


def _num_lines(data: dict[str, Any], i: int) -> int:
    idx = data.get(f"lines_junc_idx{i}")
    return 0 if idx is None else int(idx.shape[1])


def _num_junctions(data: dict[str, Any], i: int) -> int:
    idx = data.get(f"lines_junc_idx{i}")
    return 0 if idx is None or idx.numel() == 0 else int(idx.max()) + 1


# ----------------------------------------------------------------------------- LightGlue (+ endpoints)
def _load_lightglue_state(weights: str | Path) -> dict[str, Tensor]:
    from lightgluestick.weights import resolve

    path = resolve(weights)
    sd = torch.load(str(path), map_location="cpu", weights_only=True)
    if isinstance(sd, dict) and "model" in sd and isinstance(sd["model"], dict):
        sd = sd["model"]
    if not isinstance(sd, dict) or not all(torch.is_tensor(v) for v in sd.values()):
        raise ValueError(f"{path}: not a LightGlue state dict")
    sd = {k[len("matcher."):] if k.startswith("matcher.") else k: v for k, v in sd.items()}
    # older LightGlue checkpoints name the layers `self_attn.{i}` / `cross_attn.{i}` (LG `#L427-434`)
    out = {}
    for k, v in sd.items():
        for kind in ("self_attn", "cross_attn"):
            if k.startswith(f"{kind}."):
                i, rest = k[len(kind) + 1:].split(".", 1)
                k = f"transformers.{i}.{kind}.{rest}"
        out[k] = v
    return out


class LightGlueEndpoints(nn.Module):
    """LightGlue on all nodes → point matches; lines by pairing endpoint probabilities (see module doc).

    Args:
        weights: LightGlue checkpoint, a registry name or a path (default ``"aliked-lightglue"``).
        points_only: run on the plain keypoints only (nodes ``J:``) and return no line matches
            (the ``"lightglue"`` baseline).
        filter_threshold: LightGlue's point match threshold (0.1).
        line_threshold: minimum line score of a mutual line pair (0.1).
        depth_confidence, width_confidence: LightGlue's early stop and pruning (-1: off; pruning
            must stay off for the line pairing, which needs the full assignment).
    """

    def __init__(self, weights: str | Path = "aliked-lightglue", points_only: bool = False,
                 filter_threshold: float = 0.1, line_threshold: float = 0.1,
                 depth_confidence: float = -1, width_confidence: float = -1):
        super().__init__()
        from kornia.feature import LightGlue

        if width_confidence > 0 and not points_only:
            raise ValueError("width_confidence (pruning) must be -1 for line matching: the endpoint pairing "
                             "needs the full assignment matrix")
        sd = _load_lightglue_state(weights)
        if "posenc.Wr.weight" not in sd or "log_assignment.0.final_proj.weight" not in sd:
            raise ValueError(f"weights {weights!r} do not look like a LightGlue checkpoint (no posenc/log_assignment)")
        dim = int(sd["log_assignment.0.final_proj.weight"].shape[0])
        input_dim = int(sd["input_proj.weight"].shape[1]) if "input_proj.weight" in sd else dim
        n_layers = 1 + max(int(k.split(".")[1]) for k in sd if k.startswith("transformers."))
        self.net = LightGlue(features=None, input_dim=input_dim, descriptor_dim=dim, n_layers=n_layers,
                             filter_threshold=filter_threshold, depth_confidence=depth_confidence,
                             width_confidence=width_confidence, flash=False)
        res = self.net.load_state_dict(sd, strict=False)
        missing = [k for k in res.missing_keys if k != "confidence_thresholds"]
        if missing or res.unexpected_keys:
            raise ValueError(f"weights {weights!r} do not fit LightGlue: missing {missing[:5]}, "
                             f"unexpected {list(res.unexpected_keys)[:5]}")
        self.net.eval()
        self.input_dim = input_dim
        self.points_only = bool(points_only)
        self.line_threshold = float(line_threshold)

    def _run(self, kpts0: Tensor, kpts1: Tensor, desc0: Tensor, desc1: Tensor,
             size0: Tensor, size1: Tensor) -> dict[str, Tensor]:
        # kornia rejects keypoints outside the image after normalisation; a junction can sit a
        # fraction of a pixel outside (merged endpoints), so clamp it onto the border.
        k0 = torch.minimum(kpts0.clamp(min=0), size0[:, None] - 1)
        k1 = torch.minimum(kpts1.clamp(min=0), size1[:, None] - 1)
        return self.net({"image0": {"keypoints": k0, "descriptors": desc0, "image_size": size0},
                         "image1": {"keypoints": k1, "descriptors": desc1, "image_size": size1}})

    @torch.inference_mode()
    def forward(self, data: dict[str, Any]) -> dict[str, Tensor]:
        check_inputs(data)
        kpts0, kpts1 = data["keypoints0"], data["keypoints1"]
        desc0, desc1 = data["descriptors0"], data["descriptors1"]
        for i, d in enumerate((desc0, desc1)):
            if d.shape[-1] != self.input_dim:
                raise ValueError(f"descriptors{i} have {d.shape[-1]} channels but the LightGlue weights expect {self.input_dim}")
        wdtype = self.net.posenc.Wr.weight.dtype
        desc0, desc1 = desc0.to(wdtype), desc1.to(wdtype)
        size0, size1 = _view_size(data, 0, kpts0), _view_size(data, 1, kpts1)
        b, n, m = kpts0.shape[0], kpts0.shape[1], kpts1.shape[1]
        l0, l1 = _num_lines(data, 0), _num_lines(data, 1)
        dev = kpts0.device
        out: dict[str, Tensor] = {
            "matches0": torch.full((b, n), -1, dtype=torch.long, device=dev),
            "matches1": torch.full((b, m), -1, dtype=torch.long, device=dev),
            "matching_scores0": kpts0.new_zeros(b, n),
            "matching_scores1": kpts1.new_zeros(b, m),
        }
        out.update(_line_outputs(b, l0, l1, kpts0))
        if self.points_only:
            j0, j1 = _num_junctions(data, 0), _num_junctions(data, 1)
            if n - j0 == 0 or m - j1 == 0:
                return out
            r = self._run(kpts0[:, j0:], kpts1[:, j1:], desc0[:, j0:], desc1[:, j1:], size0, size1)
            m0, m1 = r["matches0"], r["matches1"]
            out["matches0"][:, j0:] = torch.where(m0 >= 0, m0 + j1, -1)
            out["matches1"][:, j1:] = torch.where(m1 >= 0, m1 + j0, -1)
            out["matching_scores0"][:, j0:] = r["matching_scores0"].to(kpts0.dtype)
            out["matching_scores1"][:, j1:] = r["matching_scores1"].to(kpts0.dtype)
            return out
        if n == 0 or m == 0:
            return out
        r = self._run(kpts0, kpts1, desc0, desc1, size0, size1)
        out.update(matches0=r["matches0"], matches1=r["matches1"],
                   matching_scores0=r["matching_scores0"].to(kpts0.dtype),
                   matching_scores1=r["matching_scores1"].to(kpts0.dtype))
        out["log_assignment"] = r["log_assignment"]
        if l0 and l1:
            prob = r["log_assignment"][:, :-1, :-1].exp().to(kpts0.dtype)
            raw = endpoint_line_scores(prob, data["lines_junc_idx0"], data["lines_junc_idx1"])
            lm0, lm1, ls0, ls1 = mutual_nn(raw, self.line_threshold)
            out.update(line_matches0=lm0, line_matches1=lm1, line_matching_scores0=ls0, line_matching_scores1=ls1,
                       raw_line_scores=raw)
        return out


# ----------------------------------------------------------------------------- nearest neighbour
class NearestNeighbour(nn.Module):
    """Mutual nearest neighbour on descriptor cosine similarity, for points and (via endpoints) lines.

    Args:
        threshold: minimum cosine similarity of a point match (None: none).
        ratio: Lowe ratio on descriptor distances, ``d1 / d2 < ratio`` in both directions (None: none).
        line_threshold: minimum line similarity ``0.5 * max(s00 + s11, s01 + s10)`` (None: none).
    """

    def __init__(self, threshold: float | None = None, ratio: float | None = None,
                 line_threshold: float | None = None):
        super().__init__()
        for name, v, lo, hi in (("threshold", threshold, -1.0, 1.0), ("ratio", ratio, 0.0, 1.0),
                                ("line_threshold", line_threshold, -1.0, 1.0)):
            if v is not None and not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise ValueError(f"{name} must be None or in [{lo}, {hi}], got {v!r}")
        self.threshold, self.ratio, self.line_threshold = threshold, ratio, line_threshold

    @torch.inference_mode()
    def forward(self, data: dict[str, Any]) -> dict[str, Tensor]:
        check_inputs(data)
        d0 = torch.nn.functional.normalize(data["descriptors0"], dim=-1)
        d1 = torch.nn.functional.normalize(data["descriptors1"], dim=-1)
        if d0.shape[-1] != d1.shape[-1]:
            raise ValueError(f"descriptors0 ({d0.shape[-1]}-d) and descriptors1 ({d1.shape[-1]}-d) differ in size")
        sim = (d0 @ d1.transpose(-1, -2)).clamp(-1, 1)  # [B, N, M] cosine similarity
        b, n, m = sim.shape
        if self.ratio is not None and n > 1 and m > 1:
            dist = (2 - 2 * sim).clamp(min=0).sqrt()
            t0 = dist.topk(2, dim=2, largest=False).values
            t1 = dist.topk(2, dim=1, largest=False).values
            ok0 = t0[..., 0] < self.ratio * t0[..., 1]  # [B, N]
            ok1 = t1[:, 0] < self.ratio * t1[:, 1]  # [B, M]
            # a pair failing the ratio test in either direction can still be a mutual NN; drop it after
            m0, m1, s0, s1 = mutual_nn(sim, self.threshold)
            keep0 = (m0 >= 0) & ok0 & ok1.gather(1, m0.clamp(min=0))
            m0 = torch.where(keep0, m0, -1)
            m1 = torch.where((m1 >= 0) & keep0.gather(1, m1.clamp(min=0)), m1, -1)
        else:
            m0, m1, s0, s1 = mutual_nn(sim, self.threshold)
        out = {"matches0": m0, "matches1": m1,
               "matching_scores0": torch.where(s0 != 0, (1 + s0) / 2, s0),
               "matching_scores1": torch.where(s1 != 0, (1 + s1) / 2, s1)}
        l0, l1 = _num_lines(data, 0), _num_lines(data, 1)
        out.update(_line_outputs(b, l0, l1, sim))
        if l0 and l1:
            raw = endpoint_line_scores(sim, data["lines_junc_idx0"], data["lines_junc_idx1"])
            lm0, lm1, ls0, ls1 = mutual_nn(raw, self.line_threshold)
            out.update(line_matches0=lm0, line_matches1=lm1,
                       line_matching_scores0=torch.where(ls0 != 0, (1 + ls0) / 2, ls0),
                       line_matching_scores1=torch.where(ls1 != 0, (1 + ls1) / 2, ls1), raw_line_scores=raw)
        return out


# ----------------------------------------------------------------------------- LBD
def _to_gray_uint8(image: Any, name: str) -> np.ndarray:
    """numpy ``[H, W]`` / ``[H, W, 3|4]`` (RGB) or a tensor ``[C, H, W]`` / ``[1, C, H, W]`` → uint8 ``[H, W]``."""
    if torch.is_tensor(image):
        t = image.detach().cpu()
        if t.ndim == 4:
            if t.shape[0] != 1:
                raise ValueError(f"{name}: batch size must be 1, got {t.shape[0]}")
            t = t[0]
        if t.ndim == 3:
            if t.shape[0] not in (1, 3, 4):
                raise ValueError(f"{name}: tensor must be [C, H, W] with C in 1, 3, 4, got {tuple(t.shape)}")
            t = t[:3] if t.shape[0] >= 3 else t[:1]
            arr = t.permute(1, 2, 0).numpy()
        elif t.ndim == 2:
            arr = t.numpy()
        else:
            raise ValueError(f"{name}: tensor must be [C, H, W], got {tuple(t.shape)}")
        arr = arr.astype(np.float32)
        if arr.size and arr.max() <= 1.0:
            arr = arr * 255.0
    elif isinstance(image, np.ndarray):
        arr = image
    else:
        raise TypeError(f"{name} must be a numpy array or a tensor, got {type(image).__name__}")
    if arr.ndim == 3:
        if arr.shape[2] == 1:
            arr = arr[..., 0]
        elif arr.shape[2] in (3, 4):
            a = arr[..., :3].astype(np.float32)
            arr = 0.299 * a[..., 0] + 0.587 * a[..., 1] + 0.114 * a[..., 2]
        else:
            raise ValueError(f"{name} must have 1, 3 or 4 channels, got {arr.shape[2]}")
    if arr.ndim != 2 or min(arr.shape) < 2:
        raise ValueError(f"{name} must be a 2-D image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        arr = arr.astype(np.float32)
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} has non-finite values")
        if not torch.is_tensor(image) and np.issubdtype(image.dtype, np.floating) and arr.size and arr.max() <= 1.0:
            arr = arr * 255.0  # float image in [0, 1]
        arr = np.clip(np.round(arr), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(arr)


#: how to get OpenCV's contrib modules (``cv2.line_descriptor``) in place of the package's opencv-python:
#: its contrib build of the same version (a pip extra cannot replace a dependency, and two OpenCV wheels in
#: one environment both write ``cv2/``)
CONTRIB_HINT = ("V=$(python -c 'import cv2; print(cv2.__version__)') && pip uninstall -y opencv-python && "
                "pip install \"opencv-contrib-python==$V.*\"")


def lbd_available() -> bool:
    """Whether the installed OpenCV has the contrib module the LBD baseline needs (``cv2.line_descriptor``)."""
    import cv2

    return hasattr(cv2, "line_descriptor")


def require_line_descriptor():
    """``cv2.line_descriptor``, or an ImportError saying how to install OpenCV's contrib modules."""
    import cv2

    if not hasattr(cv2, "line_descriptor"):
        raise ImportError(f"the LBD baseline needs OpenCV's contrib modules (cv2.line_descriptor), which "
                          f"opencv-python {cv2.__version__} does not have: swap in the contrib build of the same "
                          f"version: {CONTRIB_HINT} (docs/integrations.md, 'OpenCV')")
    return cv2.line_descriptor


def keylines_from_segments(segments: np.ndarray):
    """``float [L, 2, 2]`` (x, y) segments → list of ``cv2.line_descriptor.KeyLine`` (octave 0).

    The LBD descriptor reads only the endpoints, ``angle``, ``numOfPixels`` (support length),
    ``octave`` and ``class_id`` (opencv_contrib ``binary_descriptor.cpp``, ``computeImpl`` /
    ``computeLBD``); the other fields are filled for completeness.
    """
    line_descriptor = require_line_descriptor()
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
    d = seg[:, 1] - seg[:, 0]
    length = np.hypot(d[:, 0], d[:, 1])
    angle = np.arctan2(d[:, 1], d[:, 0])
    mid = seg.mean(1)
    out = []
    for i in range(len(seg)):  # building KeyLine objects has no vectorised API
        kl = line_descriptor.KeyLine()
        (sx, sy), (ex, ey) = seg[i]
        kl.startPointX, kl.startPointY, kl.endPointX, kl.endPointY = float(sx), float(sy), float(ex), float(ey)
        kl.sPointInOctaveX, kl.sPointInOctaveY = float(sx), float(sy)
        kl.ePointInOctaveX, kl.ePointInOctaveY = float(ex), float(ey)
        kl.octave, kl.class_id = 0, i
        kl.angle = float(angle[i])
        kl.lineLength = float(length[i])
        kl.numOfPixels = max(int(round(length[i])), 1)
        kl.pt = (float(mid[i, 0]), float(mid[i, 1]))
        kl.size = float(abs(d[i, 0] * d[i, 1]))
        kl.response = 1.0
        out.append(kl)
    return out


def orient_by_gradient(gray: np.ndarray, segments: np.ndarray, samples: int = 16) -> np.ndarray:
    """Reorder endpoints so that the mean image gradient along each segment points to its left.

    Left of the direction ``d = p1 - p0`` means along ``n = (-d_y, d_x)`` (x right, y down). This is
    the convention of the package's OpenCV LSD segments (a no-op for them); LBD depends on the
    endpoint order, so segments from a detector without a consistent orientation (EDLines) are
    made comparable. Sobel gradients, sampled at ``samples`` points inside the segment.

    Args:
        gray: ``uint8 [H, W]``.
        segments: ``[L, 2, 2]`` (x, y).

    Returns:
        ``float64 [L, 2, 2]``, a copy with some segments' endpoints swapped.
    """
    import cv2

    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2).copy()
    if len(seg) == 0:
        return seg
    g = gray.astype(np.float32)
    gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    t = np.linspace(0.1, 0.9, samples)[None, :, None]
    pts = seg[:, None, 0] * (1 - t) + seg[:, None, 1] * t  # [L, S, 2]
    x = np.clip(np.round(pts[..., 0]).astype(np.int64), 0, g.shape[1] - 1)
    y = np.clip(np.round(pts[..., 1]).astype(np.int64), 0, g.shape[0] - 1)
    grad = np.stack([gx[y, x], gy[y, x]], -1).mean(1)  # [L, 2]
    d = seg[:, 1] - seg[:, 0]
    flip = (grad[:, 0] * -d[:, 1] + grad[:, 1] * d[:, 0]) < 0
    seg[flip] = seg[flip][:, ::-1]
    return seg


class LBD:
    """OpenCV LBD binary descriptors on the given segments + Hamming cross-check matching (lines only).

    Call as ``lbd(data, image0=..., image1=...)`` (or with ``data["image0"]``/``data["image1"]``):
    uint8/float numpy images ``[H, W]`` or ``[H, W, 3]`` (RGB), or tensors ``[C, H, W]`` in [0, 1].
    Segments: ``orig_lines{i}`` ``[1, L, 2, 2]`` if present (the detected segments), else ``lines{i}``.

    Args:
        cross_check: keep only mutual best matches (OpenCV ``BFMatcher(crossCheck=True)``).
        max_distance: drop matches whose Hamming distance (0..256) exceeds this (None: keep all).
        width_of_band: LBD band width (OpenCV default 7).
        orient: describe each segment in the endpoint order of :func:`orient_by_gradient` (the
            returned indices are unchanged); False: in the given order.
    """

    def __init__(self, cross_check: bool = True, max_distance: int | None = None, width_of_band: int = 7,
                 orient: bool = True):
        if max_distance is not None and not (0 <= max_distance <= 256):
            raise ValueError(f"max_distance must be in [0, 256], got {max_distance!r}")
        if not (isinstance(width_of_band, int) and width_of_band >= 1):
            raise ValueError(f"width_of_band must be a positive integer, got {width_of_band!r}")
        require_line_descriptor()  # before any work
        self.cross_check, self.max_distance, self.width_of_band = cross_check, max_distance, width_of_band
        self.orient = bool(orient)

    def describe(self, image: Any, segments: np.ndarray) -> np.ndarray:
        """``uint8 [L, 32]`` LBD descriptors of ``segments`` (``[L, 2, 2]``) in ``image``."""
        line_descriptor = require_line_descriptor()
        gray = _to_gray_uint8(image, "image")
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
        if len(seg) == 0:
            return np.zeros((0, 32), np.uint8)
        if self.orient:
            seg = orient_by_gradient(gray, seg)
        bd = line_descriptor.BinaryDescriptor.createBinaryDescriptor()
        bd.setWidthOfBand(self.width_of_band)
        _, desc = bd.compute(gray, keylines_from_segments(seg))
        if desc is None or desc.shape != (len(seg), 32):
            raise RuntimeError(f"LBD returned {None if desc is None else desc.shape} descriptors for {len(seg)} segments")
        return desc

    def __call__(self, data: dict[str, Any], image0: Any = None, image1: Any = None) -> dict[str, Tensor]:
        import cv2

        check_inputs(data, need_descriptors=False)
        images = [image0 if image0 is not None else data.get("image0"),
                  image1 if image1 is not None else data.get("image1")]
        for i, im in enumerate(images):
            if im is None:
                raise ValueError(f"LBD needs the images: pass image{i}=... or data['image{i}']")
        ref = data["keypoints0"]
        b, n, m = 1, data["keypoints0"].shape[1], data["keypoints1"].shape[1]
        segs = []
        for i in (0, 1):
            s = data.get(f"orig_lines{i}", data.get(f"lines{i}"))
            if s is None:
                s = torch.zeros(1, 0, 2, 2)
            if not torch.is_tensor(s) or s.ndim != 4 or s.shape[0] != 1 or s.shape[2:] != (2, 2):
                raise ValueError(f"orig_lines{i}/lines{i} must be a tensor [1, L, 2, 2]")
            segs.append(s[0].detach().cpu().double().numpy())
        l0, l1 = len(segs[0]), len(segs[1])
        out: dict[str, Tensor] = {
            "matches0": torch.full((b, n), -1, dtype=torch.long, device=ref.device),
            "matches1": torch.full((b, m), -1, dtype=torch.long, device=ref.device),
            "matching_scores0": ref.new_zeros(b, n), "matching_scores1": ref.new_zeros(b, m),
        }
        out.update(_line_outputs(b, l0, l1, ref))
        if l0 == 0 or l1 == 0:
            return out
        d0, d1 = self.describe(images[0], segs[0]), self.describe(images[1], segs[1])
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=self.cross_check)
        found = matcher.match(d0, d1)
        if not found:
            return out
        q = np.array([f.queryIdx for f in found], np.int64)
        t = np.array([f.trainIdx for f in found], np.int64)
        dist = np.array([f.distance for f in found], np.float64)
        if self.max_distance is not None:
            keep = dist <= self.max_distance
            q, t, dist = q[keep], t[keep], dist[keep]
        score = torch.as_tensor(1.0 - dist / 256.0, dtype=ref.dtype, device=ref.device)
        qt, tt = torch.as_tensor(q, device=ref.device), torch.as_tensor(t, device=ref.device)
        out["line_matches0"][0, qt] = tt
        out["line_matches1"][0, tt] = qt
        out["line_matching_scores0"][0, qt] = score
        out["line_matching_scores1"][0, tt] = score
        return out


# ----------------------------------------------------------------------------- registry
BASELINES: dict[str, Callable[..., Any]] = {
    "lg-endpoints": LightGlueEndpoints,
    "lightglue": lambda **kw: LightGlueEndpoints(points_only=True, **kw),
    "nn": NearestNeighbour,
    "lbd": LBD,
}
#: baselines whose call needs the two images (``image0=``, ``image1=``)
NEEDS_IMAGES = frozenset({"lbd"})


def build_baseline(name: str, **kwargs: Any) -> Any:
    """Instantiate the baseline ``name`` of :data:`BASELINES` (ValueError for an unknown name)."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose one of {', '.join(sorted(BASELINES))}")
    return BASELINES[name](**kwargs)


__all__ = ["LightGlueEndpoints", "NearestNeighbour", "LBD", "BASELINES", "NEEDS_IMAGES", "build_baseline",
           "mutual_nn", "endpoint_line_scores", "keylines_from_segments", "orient_by_gradient", "check_inputs",
           "lbd_available", "require_line_descriptor", "CONTRIB_HINT"]
