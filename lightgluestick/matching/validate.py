"""Input checks of the LightGlueStick matcher: bad input -> a clear ``ValueError``/``TypeError``.

The matcher input is the official dictionary (``../shared/fixtures/lightgluestick_parity/README.md``)
plus the optional padding masks of batched inputs (see :func:`lightgluestick.matching.pad_batch`):

============================  =========================  ==========================================
key (``i`` = 0, 1)            shape / dtype              meaning
============================  =========================  ==========================================
``keypoints{i}``              ``[B, N, 2]`` float         node (x, y) pixels, the ``J`` junctions first
``descriptors{i}``            ``[B, N, D]`` float         one row per node (**not** ``[B, D, N]``)
``lines_junc_idx{i}``         ``[B, L, 2]`` integer       node index of each line endpoint (optional)
``lines{i}``                  ``[B, L, 2, 2]`` float      segments (optional; only its ``L`` is read)
``view{i}["image_size"]``     ``[B, 2]``/``[2]`` float   ``(W, H)`` (optional, see normalisation)
``keypoint_mask{i}``          ``[B, N]`` bool            ``True`` = real node (optional)
``line_mask{i}``              ``[B, L]`` bool            ``True`` = real line (optional)
============================  =========================  ==========================================

Other keys (``keypoint_scores{i}``, ...) are ignored; zero keypoints and lines are valid; nothing is modified.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import torch

__all__ = ["validate_inputs", "check_descriptor_dim", "check_matcher_memory", "free_memory"]


def check_descriptor_dim(expected: Any, given: Any, matcher: str = "the matcher", features: str = "the features",
                         hint: str = "") -> None:
    """The one check (and wording), everywhere, that descriptors of size ``given`` fit the matcher's
    ``input_dim`` ``expected`` (either None: unknown, not checked); else a ValueError
    ``"{matcher} expect {expected}-d descriptors, {features} give {given}-d{hint}"`` (``matcher``,
    ``features``: plural nouns naming the two sides; ``hint``: what to do instead)."""
    if expected is None or given is None or int(expected) == int(given):
        return
    raise ValueError(f"{matcher} expect {int(expected)}-d descriptors, {features} give {int(given)}-d{hint}")


def _tensor(data: Mapping[str, Any], key: str, required: bool = True) -> torch.Tensor | None:
    if key not in data or data[key] is None:
        if required:
            raise ValueError(f"missing key {key!r} in the matcher input")
        return None
    value = data[key]
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{key!r} must be a torch.Tensor, got {type(value).__name__}")
    return value


def _finite(key: str, t: torch.Tensor) -> None:
    if t.numel() and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{key!r} contains NaN or inf values")


#: bytes the matcher holds per pair of nodes (and per pair of lines) of the two images: its float32
#: score and assignment matrices, about four live copies at once
BYTES_PER_PAIR = 16
#: sizes under this many bytes are not compared with the free memory (no system call on the hot path)
_CHECK_FROM_BYTES = 1 << 30


def free_memory(device: torch.device | None = None) -> int | None:
    """Bytes free for the matcher on ``device``: the GPU's free memory for CUDA, the memory the system says
    is available (``MemAvailable`` of ``/proc/meminfo``, else the physical memory) otherwise; None if
    unknown."""
    if device is not None and torch.device(device).type == "cuda":
        try:
            return int(torch.cuda.mem_get_info(torch.device(device))[0])
        except (RuntimeError, AssertionError):
            return None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def check_matcher_memory(nodes: tuple[int, int], lines: tuple[int, int], batch: int = 1,
                         device: torch.device | None = None) -> None:
    """The matcher's score matrices of ``nodes`` (N0, N1) and ``lines`` (L0, L1) fit in the free memory
    (:func:`free_memory`, :data:`BYTES_PER_PAIR`); else a ValueError naming the counts, the bytes needed,
    the limit and ``--max-lines`` / ``--max-keypoints``, before any of the work."""
    (n0, n1), (l0, l1) = nodes, lines
    need = BYTES_PER_PAIR * batch * (n0 * n1 + l0 * l1)
    if need < _CHECK_FROM_BYTES:
        return
    free = free_memory(device)
    if free is None or need <= free:
        return
    gb = 1e9
    limit = int(math.sqrt(free / BYTES_PER_PAIR / batch / 5))  # L lines and their 2 L junctions an image
    raise ValueError(f"matching {l0} x {l1} lines ({n0} x {n1} nodes, junctions included) needs about "
                     f"{need / gb:.0f} GB, more than the {free / gb:.0f} GB free on {device or 'cpu'}: at most about "
                     f"{limit} lines an image fit (with their junctions); pass --max-lines N (max_lines=N), "
                     f"--max-keypoints N, or fewer segments")


#: keypoints may lie this far outside the image (px, plus a fraction of its side): the official frame's
#: offsets and sub-pixel refinement put some just beyond the border; further out is an error
KEYPOINT_TOLERANCE_PX = 2.0
KEYPOINT_TOLERANCE_FRACTION = 0.02


def _inside(key: str, kpts: torch.Tensor, size: torch.Tensor, kmask: torch.Tensor | None, i: int) -> None:
    """Every real keypoint lies inside ``(W, H)`` up to the tolerance (one vectorised check)."""
    if kpts.shape[1] == 0:
        return
    wh = size.to(device=kpts.device, dtype=kpts.dtype).reshape(-1, 1, 2)
    tol = KEYPOINT_TOLERANCE_PX + KEYPOINT_TOLERANCE_FRACTION * wh
    out = ((kpts < -tol) | (kpts > wh + tol)).any(-1)
    if kmask is not None:
        out &= kmask
    if bool(out.any()):
        b, n = (int(v) for v in torch.nonzero(out)[0])
        w, h = (float(v) for v in wh[min(b, wh.shape[0] - 1), 0])
        x, y = (float(v) for v in kpts[b, n])
        raise ValueError(f"{key!r}: {int(out.sum())} keypoint(s) outside the image of 'view{i}[\"image_size\"]' = "
                         f"({w:g}, {h:g}), e.g. node {n} at ({x:.6g}, {y:.6g}) (pixels of that image are expected)")


def _count_lines(data: Mapping[str, Any], i: int) -> int:
    for key in (f"lines_junc_idx{i}", f"lines{i}"):
        t = data.get(key)
        if isinstance(t, torch.Tensor) and t.dim() >= 2:
            return int(t.shape[1])
    return 0


def validate_inputs(data: Mapping[str, Any], descriptor_dim: int) -> None:
    """Check a matcher input dictionary; raise ``ValueError``/``TypeError`` naming the problem.

    Args:
        data: the input dictionary (see the module docstring for the keys).
        descriptor_dim: expected descriptor size ``D`` (the model's ``input_dim``).

    Raises:
        TypeError: a value of the wrong type or dtype (e.g. float ``lines_junc_idx``).
        ValueError: a missing key, a shape mismatch, non-finite coordinates or descriptors, keypoints
            outside ``image_size`` (beyond the tolerance), out-of-range junction indices, lines without
            junction indices, mismatched batch sizes, more nodes or lines than the free memory holds.
    """
    if not isinstance(data, Mapping):
        raise TypeError(f"the matcher input must be a dict, got {type(data).__name__}")
    batch = None
    for i in (0, 1):
        kk, dk = f"keypoints{i}", f"descriptors{i}"
        kpts = _tensor(data, kk)
        desc = _tensor(data, dk)
        if not kpts.is_floating_point():
            raise TypeError(f"{kk!r} must be a floating point tensor, got {kpts.dtype}")
        if kpts.dim() != 3 or kpts.shape[-1] != 2:
            raise ValueError(f"{kk!r} must have shape [B, N, 2], got {list(kpts.shape)}")
        B, N = kpts.shape[0], kpts.shape[1]
        if batch is None:
            batch = B
        elif B != batch:
            raise ValueError(f"batch size mismatch: {kk!r} has B={B}, keypoints0 has B={batch}")
        if not desc.is_floating_point():
            raise TypeError(f"{dk!r} must be a floating point tensor, got {desc.dtype}")
        if desc.dim() != 3:
            raise ValueError(f"{dk!r} must have shape [B, N, {descriptor_dim}], got {list(desc.shape)}")
        if desc.shape[0] != B:
            raise ValueError(f"batch size mismatch: {dk!r} has B={desc.shape[0]}, {kk!r} has B={B}")
        if desc.shape[-1] != descriptor_dim:
            if desc.shape[1] == descriptor_dim and desc.shape[2] == N:
                raise ValueError(
                    f"{dk!r} has shape {list(desc.shape)}, which looks like the [B, D, N] layout; "
                    f"the matcher expects [B, N, D] = [{B}, {N}, {descriptor_dim}] (transpose it)"
                )
            check_descriptor_dim(descriptor_dim, desc.shape[-1], "the matcher's layers", f"the features ({dk!r})")
        if desc.shape[1] != N:
            raise ValueError(f"{dk!r} has {desc.shape[1]} rows but {kk!r} has {N} keypoints")
        _finite(kk, kpts)
        _finite(dk, desc)

        kmask = _tensor(data, f"keypoint_mask{i}", required=False)
        if kmask is not None:
            if kmask.dtype != torch.bool:
                raise TypeError(f"'keypoint_mask{i}' must be a bool tensor, got {kmask.dtype}")
            if kmask.shape != (B, N):
                raise ValueError(f"'keypoint_mask{i}' must have shape [{B}, {N}], got {list(kmask.shape)}")

        lines = _tensor(data, f"lines{i}", required=False)
        jidx = _tensor(data, f"lines_junc_idx{i}", required=False)
        L = None
        if lines is not None:
            if lines.dim() != 4 or lines.shape[-2:] != (2, 2):
                raise ValueError(f"'lines{i}' must have shape [B, L, 2, 2], got {list(lines.shape)}")
            if lines.shape[0] != B:
                raise ValueError(f"batch size mismatch: 'lines{i}' has B={lines.shape[0]}, {kk!r} has B={B}")
            L = lines.shape[1]
            if jidx is None and L > 0:
                raise ValueError(
                    f"'lines{i}' holds {L} lines but 'lines_junc_idx{i}' is missing: the matcher "
                    "needs the node index of every line endpoint"
                )
        if jidx is not None:
            if jidx.dtype == torch.bool or jidx.is_floating_point() or jidx.is_complex():
                raise TypeError(f"'lines_junc_idx{i}' must be an integer tensor, got {jidx.dtype}")
            if jidx.dim() != 3 or jidx.shape[-1] != 2:
                raise ValueError(f"'lines_junc_idx{i}' must have shape [B, L, 2], got {list(jidx.shape)}")
            if jidx.shape[0] != B:
                raise ValueError(
                    f"batch size mismatch: 'lines_junc_idx{i}' has B={jidx.shape[0]}, {kk!r} has B={B}"
                )
            if L is not None and jidx.shape[1] != L:
                raise ValueError(
                    f"'lines_junc_idx{i}' has {jidx.shape[1]} lines but 'lines{i}' has {L}"
                )
            L = jidx.shape[1]
        lmask = _tensor(data, f"line_mask{i}", required=False)
        if lmask is not None:
            if lmask.dtype != torch.bool:
                raise TypeError(f"'line_mask{i}' must be a bool tensor, got {lmask.dtype}")
            if lmask.shape != (B, L or 0):
                raise ValueError(f"'line_mask{i}' must have shape [{B}, {L or 0}], got {list(lmask.shape)}")
        if jidx is not None and jidx.numel():
            idx = jidx.long()
            valid = lmask[..., None].expand_as(idx) if lmask is not None else torch.ones_like(idx, dtype=torch.bool)
            bad = valid & ((idx < 0) | (idx >= N))
            if bool(bad.any()):
                v = int(idx[bad][0])
                raise ValueError(
                    f"'lines_junc_idx{i}' holds index {v}, out of range for {N} nodes in "
                    f"{kk!r} (valid: 0..{N - 1})"
                )
            if kmask is not None:
                hit = torch.gather(kmask, 1, idx.clamp(0, max(N - 1, 0)).flatten(1)).view_as(idx)
                if bool((valid & ~hit).any()):
                    raise ValueError(f"'lines_junc_idx{i}' points at padded nodes (keypoint_mask{i} is False)")

        view = data.get(f"view{i}")
        if view is not None:
            if not isinstance(view, Mapping):
                raise TypeError(f"'view{i}' must be a dict, got {type(view).__name__}")
            size = view.get("image_size")
            if size is not None:
                size = torch.as_tensor(size)
                ok = (size.dim() == 1 and size.shape[0] == 2) or (
                    size.dim() == 2 and size.shape[1] == 2 and size.shape[0] in (1, B)
                )
                if not ok:
                    raise ValueError(
                        f"'view{i}[\"image_size\"]' must have shape [B, 2], [1, 2] or [2] (W, H), "
                        f"got {list(size.shape)}"
                    )
                if not bool(torch.isfinite(size.double()).all()) or bool((size <= 0).any()):
                    raise ValueError(f"'view{i}[\"image_size\"]' must be finite and positive, got {size.tolist()}")
                _inside(kk, kpts, size, kmask, i)
    sizes = [(data[f"keypoints{i}"].shape[1], _count_lines(data, i)) for i in (0, 1)]
    check_matcher_memory((sizes[0][0], sizes[1][0]), (sizes[0][1], sizes[1][1]), batch or 1,
                         data["keypoints0"].device)
    d0, d1 = data["descriptors0"].shape[-1], data["descriptors1"].shape[-1]
    if d0 != d1:
        raise ValueError(f"descriptor dimensions differ: {d0} (descriptors0) vs {d1} (descriptors1)")
