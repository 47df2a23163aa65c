"""Checks of what is read from ``features.h5`` and ``matches.h5`` (ours, hand-edited or foreign), for every
reader: a missing group, dataset or attribute, a wrong shape or dtype, a non-finite coordinate, an empty
image size or an index out of range is a ValueError naming the file, the group and the key.

Stored matches carry per image a **fingerprint** of the features they index, ``"<N>:<hash>"`` (node count,
first 16 hex digits of the SHA-256 of ``keypoints`` as little-endian float32 in C order), as the pair
attributes ``fingerprint0`` / ``fingerprint1`` (:func:`keypoints_fingerprint`): a pair whose fingerprints
differ from the features' is matched again by ``match-pairs`` and refused by every other reader
(:func:`check_pair_fingerprints`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def keypoints_fingerprint(keypoints: np.ndarray) -> str:
    """``"<N>:<16 hex digits>"``: the node count and a hash of ``keypoints [N, 2]`` (as float32)."""
    kp = np.ascontiguousarray(np.asarray(keypoints), dtype="<f4").reshape(-1, 2)
    return f"{len(kp)}:{hashlib.sha256(kp.tobytes()).hexdigest()[:16]}"


def _fail(where: str, key: str, problem: str) -> ValueError:
    return ValueError(f"{where}, key '{key}': {problem}")


def _shape(a: np.ndarray) -> str:
    return "x".join(str(s) for s in a.shape) or "scalar"


def _ints(where: str, key: str, a: np.ndarray, shape: tuple[int | None, ...], floats: bool = False) -> None:
    """``a`` is of ``shape`` (None: any length) and holds integers (``floats``: or floats, all finite)."""
    if not (np.issubdtype(a.dtype, np.integer) or (floats and np.issubdtype(a.dtype, np.floating))):
        raise _fail(where, key, f"dtype {a.dtype}, expected {'floats' if floats else 'integers'}")
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
        want = "x".join("?" if s is None else str(s) for s in shape)
        raise _fail(where, key, f"shape {_shape(a)}, expected {want}")
    if floats and a.size and not np.isfinite(a).all():
        raise _fail(where, key, "holds NaN or infinite values")


def _floats(where: str, key: str, a: np.ndarray, shape: tuple[int | None, ...]) -> None:
    _ints(where, key, a, shape, floats=True)


def _size(where: str, key: str, a: np.ndarray) -> None:
    a = np.asarray(a)
    _floats(where, key, a, (2,))
    if not (a > 0).all():
        raise _fail(where, key, f"image size {a.tolist()} is not positive")


def check_image_arrays(arrays: Mapping[str, Any], attrs: Mapping[str, Any], where: str,
                       descriptor_dim: int | None = None) -> None:
    """Check any subset of one image of ``features.h5`` (layout: :mod:`.extract`) and its consistency:
    ``keypoints`` / ``matcher_keypoints`` ``[N, 2]`` finite, ``descriptors`` ``[D, N]``, ``scores`` ``[N]``,
    ``image_size`` / ``matcher_image_size`` two positive numbers, ``lines_junc_idx`` ``[L, 2]`` in ``[0, J)``
    (``J``: attribute ``num_junctions`` in ``[0, N]``, else ``N``), ``lines`` ``[L, 2, 2]``, ``line_scores``
    ``[L]``. ``where`` names the file and the group (``"'f.h5', group 'a.jpg'"``)."""
    a = {k: np.asarray(v) for k, v in arrays.items()}
    n = None
    for key in ("keypoints", "matcher_keypoints"):
        if key in a:
            _floats(where, key, a[key], (n, 2))
            n = a[key].shape[0]
    if "descriptors" in a:
        _floats(where, "descriptors", a["descriptors"], (descriptor_dim, n))
        n = a["descriptors"].shape[1]
    if "scores" in a:
        _floats(where, "scores", a["scores"], (n,))
    for key in ("image_size", "matcher_image_size"):
        if key in a:
            _size(where, key, a[key])
    if "matcher_image_size" in attrs:
        _size(where, "attribute matcher_image_size", np.asarray(attrs["matcher_image_size"]))
    nj = None
    if "num_junctions" in attrs:
        v = np.asarray(attrs["num_junctions"])
        if v.shape != () or not np.issubdtype(v.dtype, np.integer) or int(v) < 0 or (n is not None and int(v) > n):
            raise _fail(where, "attribute num_junctions", f"{v.tolist()!r} is not a count in [0, {n}]")
        nj = int(v)
    n_lines = None
    if "lines_junc_idx" in a:
        ji = a["lines_junc_idx"]
        _ints(where, "lines_junc_idx", ji, (None, 2))
        n_lines = ji.shape[0]
        top = nj if nj is not None else n
        if ji.size and (int(ji.min()) < 0 or (top is not None and int(ji.max()) >= top)):
            raise _fail(where, "lines_junc_idx", f"indices in [{int(ji.min())}, {int(ji.max())}], outside the "
                        f"{top} {'junctions' if nj is not None else 'nodes'} [0, {top})")
    if "lines" in a:
        _floats(where, "lines", a["lines"], (n_lines, 2, 2))
        n_lines = a["lines"].shape[0]
    if "line_scores" in a:
        _floats(where, "line_scores", a["line_scores"], (n_lines,))


def read_image_group(f, name: str, keys: Sequence[str], attr_keys: Sequence[str] = (), *,
                     file: Any = None, descriptor_dim: int | None = None
                     ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``(datasets, attributes)`` ``keys`` / ``attr_keys`` of the group ``name`` of the open HDF5 file ``f``
    (``features.h5``), every one present and checked (:func:`check_image_arrays`)."""
    import h5py

    where = f"'{file if file is not None else f.filename}', group '{name}'"
    g = f.get(name)
    if not isinstance(g, h5py.Group):
        raise ValueError(f"{where}: no such group (or not a group)")
    out: dict[str, np.ndarray] = {}
    for k in keys:
        d = g.get(k)
        if not isinstance(d, h5py.Dataset):
            raise _fail(where, k, "missing (not a dataset of this group)")
        out[k] = d[()]
    attrs: dict[str, Any] = {}
    for k in attr_keys:
        if k not in g.attrs:
            raise _fail(where, f"attribute {k}", "missing")
        attrs[k] = g.attrs[k]
    check_image_arrays(out, attrs, where, descriptor_dim)
    return out, attrs


def check_pair_arrays(arrays: Mapping[str, Any], where: str, n0: int, n1: int,
                      l0: int | None = None, l1: int | None = None) -> None:
    """Check one pair of ``matches.h5``: ``matches0 [n0]`` integers in ``[-1, n1)`` (node counts of the two
    images), ``matching_scores0 [n0]`` finite, and when present ``line_matches0 [l0]`` in ``[-1, l1)``."""
    a = {k: np.asarray(v) for k, v in arrays.items()}
    if "matches0" in a:
        m = a["matches0"]
        _ints(where, "matches0", m, (n0,))
        if m.size and (int(m.min()) < -1 or int(m.max()) >= n1):
            raise _fail(where, "matches0", f"node indices in [{int(m.min())}, {int(m.max())}], outside "
                        f"[-1, {n1}) (the second image has {n1} nodes)")
    if "matching_scores0" in a:
        _floats(where, "matching_scores0", a["matching_scores0"], (n0,))
    if "line_matches0" in a:
        m = a["line_matches0"]
        _ints(where, "line_matches0", m, (l0,))
        if m.size and l1 is not None and (int(m.min()) < -1 or int(m.max()) >= l1):
            raise _fail(where, "line_matches0", f"line indices in [{int(m.min())}, {int(m.max())}], outside "
                        f"[-1, {l1}) (the second image has {l1} lines)")


def check_pair_fingerprints(attrs: Mapping[str, Any], fingerprint0: str, fingerprint1: str, where: str,
                            name0: str, name1: str, features: Any) -> bool:
    """Whether the pair carries ``fingerprint0`` / ``fingerprint1`` (False: another program's file); a
    ValueError naming the image whose features changed where they differ from the features'."""
    if "fingerprint0" not in attrs and "fingerprint1" not in attrs:
        return False
    for key, want, name in (("fingerprint0", fingerprint0, name0), ("fingerprint1", fingerprint1, name1)):
        have = attrs.get(key)
        if not isinstance(have, str) or have != want:
            raise ValueError(f"{where}: matched on other features of '{name}' than '{features}' holds now "
                             f"(stored {key} {have!r}, features {want!r}): run match-pairs on these features "
                             f"again (it redoes such pairs)")
    return True


def _host(t: Any) -> np.ndarray:
    detach = getattr(t, "detach", None)
    if detach is not None:
        t = detach().cpu().numpy()
    return np.asarray(t)


def check_hloc_view(data: Mapping[str, Any], i: int) -> None:
    """Check the tensors hloc's loader gives for image ``i`` (batch first, every dataset cast to float):
    ``keypoints{i}`` / ``matcher_keypoints{i}`` ``[B, N, 2]`` finite, ``descriptors{i}`` ``[B, D, N]``,
    ``lines_junc_idx{i}`` ``[B, L, 2]`` whole numbers in ``[0, N)``, ``line_scores{i}`` ``[B, L]``,
    ``image_size{i}`` / ``matcher_image_size{i}`` positive."""
    where = f"hloc input of image {i}"

    def get(k: str) -> np.ndarray | None:
        v = data.get(f"{k}{i}")
        return None if v is None else _host(v)

    kp = get("keypoints")
    if kp is None:
        raise ValueError(f"{where}: no keypoints{i}")
    if kp.ndim != 3:
        raise _fail(where, f"keypoints{i}", f"shape {_shape(kp)}, expected Bx?x2")
    b, n = kp.shape[0], kp.shape[1]
    _floats(where, f"keypoints{i}", kp, (b, n, 2))
    mk = get("matcher_keypoints")
    if mk is not None:
        _floats(where, f"matcher_keypoints{i}", mk, (b, n, 2))
    desc = get("descriptors")
    if desc is not None:
        _floats(where, f"descriptors{i}", desc, (b, None, n))
    sc = get("scores")
    if sc is not None:
        _floats(where, f"scores{i}", sc.reshape(b, -1), (b, n))
    for key in ("image_size", "matcher_image_size"):
        v = get(key)
        if v is not None:
            if v.size != 2 * b or not np.isfinite(v).all() or not (v > 0).all():
                raise _fail(where, f"{key}{i}", f"{v.tolist()} is not a positive (W, H) per image")
    ji = get("lines_junc_idx")
    if ji is not None:
        if ji.ndim != 3 or ji.shape[0] != b or ji.shape[2] != 2:
            raise _fail(where, f"lines_junc_idx{i}", f"shape {_shape(ji)}, expected {b}x?x2")
        if ji.size:
            if not np.isfinite(ji).all() or not (ji == np.round(ji)).all():
                raise _fail(where, f"lines_junc_idx{i}", "holds values that are not node indices")
            if ji.min() < 0 or ji.max() >= n:
                raise _fail(where, f"lines_junc_idx{i}", f"indices in [{ji.min():.0f}, {ji.max():.0f}], outside "
                            f"the {n} keypoints{i} [0, {n})")
        ls = get("line_scores")
        if ls is not None:
            _floats(where, f"line_scores{i}", ls, (b, ji.shape[1]))


__all__ = ["keypoints_fingerprint", "check_image_arrays", "read_image_group", "check_pair_arrays",
           "check_pair_fingerprints", "check_hloc_view"]
