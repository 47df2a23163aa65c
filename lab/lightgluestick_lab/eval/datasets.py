"""Evaluation datasets: every loader returns a list of :class:`EvalPair`.

All loaders read the layouts described in the ``SOURCE.md`` of each folder of ``../shared/data``
(see :func:`lightgluestick.paths.data_root`); a user with the full datasets passes ``root``.
Homographies are returned as ``float64 [3, 3]`` mapping pixels of image 0 to image 1
(``[x1, y1, w] ~ H_0to1 @ [x0, y0, 1]``), normalised so that ``H[2, 2] == 1`` where possible.

Registry: :data:`DATASETS` maps a name to its loader, each callable as ``loader(root=None)``.

Ground-truth line matches (``line_matching_benchmark`` only) are given in the benchmark's own
segment indices, for both detectors shipped with it (LSD and EDLines), in :class:`LineGT`.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lightgluestick.paths import data_root

PathLike = str | Path

#: HPatches sequences left out of the standard protocol because of their size (docs/reference.md §3.1).
HPATCHES_LARGE = (
    "i_contruction", "i_crownnight", "i_dc", "i_pencils", "i_whitebuilding",
    "v_artisans", "v_astronautis", "v_talent",
)
IMAGE_EXTS = (".png", ".ppm", ".pgm", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class LineGT:
    """Real ground-truth line correspondences on a benchmark's own segments.

    Attributes:
        detector: ``"lsd"`` or ``"ed"`` (EDLines): which shipped detection the indices refer to.
        segments0, segments1: ``float64 [L, 2, 2]`` (x, y) endpoints, row = segment index.
        groups: list of ``(left, right)`` index arrays: segments of image 0 and of image 1 that
            belong to one physical line (fragmented detections, many-to-many).
        matches: ``int64 [K, 2]`` every correct ``(i, j)`` pair (the union of the groups' products).
        num_gt: the recall denominator of the benchmark, ``sum(min(len(left), len(right)))``.
    """

    detector: str
    segments0: np.ndarray
    segments1: np.ndarray
    groups: list[tuple[np.ndarray, np.ndarray]]
    matches: np.ndarray
    num_gt: int

    def is_correct(self, pairs: np.ndarray) -> np.ndarray:
        """``bool [M]``: which predicted ``(i, j)`` pairs (``int [M, 2]``) are correct."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if len(self.matches) == 0 or len(pairs) == 0:
            return np.zeros(len(pairs), dtype=bool)
        n1 = max(len(self.segments1), int(self.matches[:, 1].max()) + 1, int(pairs[:, 1].max()) + 1)
        gt_keys = self.matches[:, 0] * n1 + self.matches[:, 1]
        return np.isin(pairs[:, 0] * n1 + pairs[:, 1], gt_keys)


@dataclass
class EvalPair:
    """One image pair with its ground truth.

    Attributes:
        name: unique name within the dataset, e.g. ``"graf/1-3"``.
        image0_path, image1_path: image files (None for in-memory pairs, then ``image0``/``image1``).
        H_0to1: ``float64 [3, 3]`` homography image 0 -> image 1, or None.
        K0, K1: ``float64 [3, 3]`` intrinsics, or None.
        T_0to1: ``float64 [4, 4]`` rigid transform camera 0 -> camera 1 (``X1 = R X0 + t``), or None.
        gt_line_matches: :class:`LineGT` on the dataset's own segments, or None.
        meta: anything else (sequence, indices, the other detector's :class:`LineGT`, ...).
        image0, image1: in-memory images (``uint8 [H, W(, 3)]``), for generated pairs.
    """

    name: str
    image0_path: Path | None
    image1_path: Path | None
    H_0to1: np.ndarray | None = None
    K0: np.ndarray | None = None
    K1: np.ndarray | None = None
    T_0to1: np.ndarray | None = None
    gt_line_matches: LineGT | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    image0: np.ndarray | None = field(default=None, repr=False)
    image1: np.ndarray | None = field(default=None, repr=False)

    def images(self) -> tuple[Any, Any]:
        """What :func:`lightgluestick.io.load_image` should read: the arrays if present (generated
        on demand for synthetic pairs), else the paths."""
        if self.image0 is None and self.image1 is None and callable(self.meta.get("make")):
            img0, img1, _ = self.meta["make"]()
            return img0, img1
        a = self.image0 if self.image0 is not None else self.image0_path
        b = self.image1 if self.image1 is not None else self.image1_path
        return a, b


class DatasetNotFoundError(FileNotFoundError):
    """A dataset root is missing or holds no pairs; the message names the path."""


# ----------------------------------------------------------------------------- helpers
def _root(root: PathLike | None, name: str) -> Path:
    path = Path(root) if root is not None else data_root() / name
    if not path.is_dir():
        raise DatasetNotFoundError(f"dataset {name!r}: root folder not found: {path}")
    return path


def read_matrix(path: PathLike, shape: tuple[int, int] = (3, 3)) -> np.ndarray:
    """Read a whitespace-separated text matrix (``float64``) and check its shape."""
    path = Path(path)
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except ValueError as e:
        raise ValueError(f"not a numeric matrix file: {path} ({e})") from None
    if values.size != shape[0] * shape[1]:
        raise ValueError(f"{path}: expected {shape[0]}x{shape[1]} = {shape[0] * shape[1]} numbers, got {values.size}")
    m = values.reshape(shape)
    if not np.isfinite(m).all():
        raise ValueError(f"{path}: matrix has non-finite entries")
    return m


def _normalise_h(H: np.ndarray, path: PathLike = "") -> np.ndarray:
    if abs(np.linalg.det(H)) < 1e-12:
        raise ValueError(f"singular homography {path}")
    return H / H[2, 2] if abs(H[2, 2]) > 1e-12 else H


def _find_image(folder: Path, stem: str) -> Path | None:
    for ext in IMAGE_EXTS:
        for cand in (folder / f"{stem}{ext}", folder / f"{stem}{ext.upper()}"):
            if cand.is_file():
                return cand
    return None


def _need_pairs(pairs: list[EvalPair], name: str, root: Path, what: str) -> list[EvalPair]:
    if not pairs:
        raise DatasetNotFoundError(f"dataset {name!r}: no pairs found in {root} (expected {what})")
    return pairs


# ----------------------------------------------------------------------------- HPatches layout
def _hpatches_layout(root: Path, name: str, skip: Sequence[str]) -> list[EvalPair]:
    pairs: list[EvalPair] = []
    for seq in sorted(p for p in root.iterdir() if p.is_dir()):
        if seq.name in skip:
            continue
        ref = _find_image(seq, "1")
        if ref is None:
            continue
        for k in range(2, 7):
            img = _find_image(seq, str(k))
            hfile = seq / f"H_1_{k}"
            if img is None or not hfile.is_file():
                continue
            H = _normalise_h(read_matrix(hfile), hfile)
            pairs.append(EvalPair(
                name=f"{seq.name}/1-{k}", image0_path=ref, image1_path=img, H_0to1=H,
                meta={"sequence": seq.name, "kind": "illumination" if seq.name.startswith("i_") else
                      "viewpoint" if seq.name.startswith("v_") else "other", "index": (1, k)},
            ))
    return _need_pairs(pairs, name, root, "<seq>/1.ppm..6.ppm and <seq>/H_1_2..H_1_6")


def hpatches(root: PathLike | None = None, skip_large: bool = True) -> list[EvalPair]:
    """HPatches sequences: ``<seq>/1.ppm .. 6.ppm`` and ``<seq>/H_1_k``, pairs (1, k) for k = 2..6.

    The 8 large sequences of the standard protocol are skipped when ``skip_large``
    (docs/reference.md §3.1: 108 sequences, 540 pairs on the full release).
    """
    root_p = _root(root, "hpatches")
    return _hpatches_layout(root_p, "hpatches", HPATCHES_LARGE if skip_large else ())


def hpatches_illum_240x320(root: PathLike | None = None) -> list[EvalPair]:
    """The 240x320 illumination subset of HPatches (same layout as :func:`hpatches`)."""
    root_p = _root(root, "hpatches_illum_240x320")
    return _hpatches_layout(root_p, "hpatches_illum_240x320", ())


# ----------------------------------------------------------------------------- Oxford affine
def oxford_affine(root: PathLike | None = None) -> list[EvalPair]:
    """Oxford affine sequences ``<seq>/img1..img6`` with ``H1toNp``: pairs (1, N), N = 2..6."""
    root_p = _root(root, "oxford_affine")
    pairs: list[EvalPair] = []
    for seq in sorted(p for p in root_p.iterdir() if p.is_dir()):
        ref = _find_image(seq, "img1")
        if ref is None:
            continue
        for k in range(2, 7):
            img = _find_image(seq, f"img{k}")
            hfile = seq / f"H1to{k}p"
            if img is None or not hfile.is_file():
                continue
            pairs.append(EvalPair(
                name=f"{seq.name}/1-{k}", image0_path=ref, image1_path=img,
                H_0to1=_normalise_h(read_matrix(hfile), hfile), meta={"sequence": seq.name, "index": (1, k)},
            ))
    return _need_pairs(pairs, "oxford_affine", root_p, "<seq>/img1..img6 and <seq>/H1to2p..H1to6p")


# ----------------------------------------------------------------------------- EVD
def evd(root: PathLike | None = None) -> list[EvalPair]:
    """Extreme View Dataset: ``1/<name>.png``, ``2/<name>.png``, ``h/<name>.txt`` (H maps 1 -> 2)."""
    root_p = _root(root, "evd")
    pairs: list[EvalPair] = []
    hdir = root_p / "h"
    if hdir.is_dir():
        for hfile in sorted(hdir.glob("*.txt")):
            a, b = _find_image(root_p / "1", hfile.stem), _find_image(root_p / "2", hfile.stem)
            if a is None or b is None:
                continue
            pairs.append(EvalPair(name=hfile.stem, image0_path=a, image1_path=b,
                                  H_0to1=_normalise_h(read_matrix(hfile), hfile), meta={"sequence": hfile.stem}))
    return _need_pairs(pairs, "evd", root_p, "1/<name>.png, 2/<name>.png and h/<name>.txt")


# ----------------------------------------------------------------------------- ScanNet sample
def scannet_sample(root: PathLike | None = None,
                   pairs_file: str = "scannet_sample_pairs_with_gt.txt") -> list[EvalPair]:
    """ScanNet sample pairs (SuperGlue): K0, K1 (``[3, 3]``) and T_0to1 (``[4, 4]``, ``X1 = R X0 + t``).

    No depth maps. The EXIF rotation codes are kept in ``meta["rotation"]``; images are not rotated
    (all codes are 0 in the shipped file).
    """
    root_p = _root(root, "scannet_sample")
    txt = root_p / pairs_file
    if not txt.is_file():
        raise DatasetNotFoundError(f"dataset 'scannet_sample': pairs file not found: {txt}")
    pairs: list[EvalPair] = []
    for lineno, line in enumerate(txt.read_text().splitlines(), 1):
        tok = line.split()
        if not tok:
            continue
        if len(tok) != 38:
            raise ValueError(f"{txt}:{lineno}: expected 38 tokens (name0 name1 rot0 rot1 K0[9] K1[9] T[16]), got {len(tok)}")
        try:
            vals = np.array(tok[2:], dtype=np.float64)
        except ValueError:
            raise ValueError(f"{txt}:{lineno}: non-numeric calibration values") from None
        img0, img1 = root_p / "images" / tok[0], root_p / "images" / tok[1]
        for p in (img0, img1):
            if not p.is_file():
                raise DatasetNotFoundError(f"dataset 'scannet_sample': image not found: {p}")
        T = vals[20:36].reshape(4, 4)
        pairs.append(EvalPair(
            name=f"{Path(tok[0]).stem}_{Path(tok[1]).stem}", image0_path=img0, image1_path=img1,
            K0=vals[2:11].reshape(3, 3), K1=vals[11:20].reshape(3, 3), T_0to1=T,
            meta={"rotation": (int(vals[0]), int(vals[1]))},
        ))
    return _need_pairs(pairs, "scannet_sample", root_p, f"lines in {pairs_file}")


# ----------------------------------------------------------------------------- line matching benchmark
_GROUP = re.compile(r"\(([^)]*)\)")
#: Pairs whose shipped LSD ground truth does not fit the shipped LSD segments (upstream issue,
#: see line_matching_benchmark/SOURCE.md): their EDLines ground truth is used.
LMB_BROKEN_LSD = ("leuven", "ubc")


def read_segments(path: PathLike) -> np.ndarray:
    """Segments file of the line matching benchmark (``x1 y1 x2 y2`` per row) -> ``float64 [L, 2, 2]``."""
    path = Path(path)
    rows = [r.split() for r in path.read_text().splitlines() if r.strip()]
    if any(len(r) != 4 for r in rows):
        raise ValueError(f"{path}: every row must hold 4 numbers x1 y1 x2 y2")
    return np.array(rows, dtype=np.float64).reshape(-1, 2, 2)


def read_line_groups(path: PathLike, n0: int, n1: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Ground-truth file ``(i1,i2,...) (j1,j2,...)`` per row (0-based) -> list of index arrays.

    Raises ValueError for a malformed row or an index outside ``[0, n0)`` / ``[0, n1)``.
    """
    path = Path(path)
    groups = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = _GROUP.findall(line)
        if len(parts) != 2:
            raise ValueError(f"{path}:{lineno}: expected two groups '(i,...) (j,...)', got {line!r}")
        try:
            left, right = (np.array([int(t) for t in p.split(",") if t.strip()], dtype=np.int64) for p in parts)
        except ValueError:
            raise ValueError(f"{path}:{lineno}: non-integer index in {line!r}") from None
        if len(left) == 0 or len(right) == 0:
            raise ValueError(f"{path}:{lineno}: empty group in {line!r}")
        if left.min() < 0 or left.max() >= n0 or right.min() < 0 or right.max() >= n1:
            raise ValueError(f"{path}:{lineno}: index out of range (image 0 has {n0} segments, image 1 {n1})")
        groups.append((left, right))
    return groups


def _line_gt(folder: Path, detector: str, second: str) -> LineGT:
    prefix = {"lsd": "lsd", "ed": "ed"}[detector]
    seg0 = read_segments(folder / f"{prefix}1.txt")
    seg1 = read_segments(folder / f"{prefix}{second}.txt")
    groups = read_line_groups(folder / f"{prefix}_GroundTruthMatches.txt", len(seg0), len(seg1))
    if groups:
        matches = np.concatenate([np.stack(np.meshgrid(a, b, indexing="ij"), -1).reshape(-1, 2) for a, b in groups])
        matches = np.unique(matches, axis=0)
    else:
        matches = np.zeros((0, 2), dtype=np.int64)
    num_gt = int(sum(min(len(a), len(b)) for a, b in groups))
    return LineGT(detector, seg0, seg1, groups, matches.astype(np.int64), num_gt)


def line_matching_benchmark(root: PathLike | None = None, detector: str = "auto") -> list[EvalPair]:
    """Li et al.'s line segment matching benchmark (WACV 2016): 15 pairs with real line GT.

    Args:
        detector: which shipped segments and GT become ``gt_line_matches``: ``"auto"`` (LSD, except
            EDLines for ``leuven`` and ``ubc``, whose LSD GT is broken upstream), ``"lsd"`` (LSD
            everywhere; leuven and ubc are left out), or ``"ed"`` (EDLines everywhere). Both
            detectors' :class:`LineGT` are in ``meta["line_gt"]`` (LSD's ``None`` where broken).

    Homographies: those shipped (boat, leuven, ubc, shop_scale, drawer), and for ``bikes`` the
    Oxford ``bikes/H1to6p`` when ``<root>/../oxford_affine`` exists; otherwise ``H_0to1`` is None.
    """
    if detector not in ("auto", "lsd", "ed"):
        raise ValueError(f"detector must be 'auto', 'lsd' or 'ed', got {detector!r}")
    root_p = _root(root, "line_matching_benchmark")
    pairs: list[EvalPair] = []
    for folder in sorted(p for p in root_p.iterdir() if p.is_dir()):
        if _find_image(folder, "img1") is not None:
            im0, im1, second = _find_image(folder, "img1"), _find_image(folder, "img6"), "6"
        else:
            im0, im1, second = _find_image(folder, "1"), _find_image(folder, "2"), "2"
        if im0 is None or im1 is None or not (folder / "ed_GroundTruthMatches.txt").is_file():
            continue
        broken = folder.name in LMB_BROKEN_LSD
        gts = {"ed": _line_gt(folder, "ed", second), "lsd": None if broken else _line_gt(folder, "lsd", second)}
        if detector == "lsd" and broken:
            continue
        chosen = "ed" if (detector == "ed" or (detector == "auto" and broken)) else "lsd"
        H = None
        hfile = folder / f"H1to{second}p"
        if not hfile.is_file() and folder.name == "bikes":
            hfile = root_p.parent / "oxford_affine" / "bikes" / "H1to6p"
        if hfile.is_file():
            H = _normalise_h(read_matrix(hfile), hfile)
        pairs.append(EvalPair(
            name=folder.name, image0_path=im0, image1_path=im1, H_0to1=H, gt_line_matches=gts[chosen],
            meta={"line_gt": gts, "detector": chosen},
        ))
    return _need_pairs(pairs, "line_matching_benchmark", root_p,
                       "<pair>/{img1,img6 | 1,2}.*, lsd*.txt, ed*.txt and *_GroundTruthMatches.txt")


# ----------------------------------------------------------------------------- synthetic homographies
def _list_images(folder: Path, split: str | None, name: str = "synthetic_homography") -> list[Path]:
    if split is not None:
        listing = folder / f"{split}.txt"
        if not listing.is_file():
            raise DatasetNotFoundError(f"dataset {name!r}: split file not found: {listing}")
        files = [folder / r.strip() for r in listing.read_text().splitlines() if r.strip()]
        missing = [f for f in files if not f.is_file()]
        if missing:
            raise DatasetNotFoundError(f"dataset {name!r}: {len(missing)} listed images missing, e.g. {missing[0]}")
        return files
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_EXTS)


class _SyntheticImages:
    """Regenerates one synthetic pair on demand (same seed → same patches), so a dataset holds no pixels.

    ``kind``: ``"homography"`` (:func:`~lightgluestick_lab.sampling.sample_homography_pair`),
    ``"zoom"`` or ``"rotation"`` (:func:`~lightgluestick_lab.sampling.sample_zoom_homographies` /
    :func:`~lightgluestick_lab.sampling.sample_rotation_homographies`).
    """

    def __init__(self, path: Path, seed: Sequence[int], patch_shape: tuple[int, int], cfg: dict[str, Any],
                 kind: str = "homography"):
        if kind not in ("homography", "zoom", "rotation"):
            raise ValueError(f"unknown synthetic kind {kind!r}")
        self.path, self.seed, self.patch_shape, self.cfg, self.kind = path, tuple(seed), patch_shape, cfg, kind

    def params(self, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, float]:
        """``(H0, H1, value)`` of a zoom/rotation pair for a source of ``shape`` ``(W, H)``; value = scale or angle."""
        from lightgluestick_lab import sampling

        rng = np.random.default_rng(list(self.seed))
        fn = sampling.sample_zoom_homographies if self.kind == "zoom" else sampling.sample_rotation_homographies
        return fn(shape, self.patch_shape, rng, **self.cfg)

    def __call__(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from lightgluestick.io import load_image
        from lightgluestick_lab.sampling import sample_homography_pair, warp_pair

        img, _ = load_image(self.path)
        hwc = img.permute(1, 2, 0).numpy()
        if self.kind == "homography":
            rng = np.random.default_rng(list(self.seed))
            return sample_homography_pair(hwc, rng, patch_shape=self.patch_shape, **self.cfg)
        H0, H1, _ = self.params((hwc.shape[1], hwc.shape[0]))
        return warp_pair(hwc, H0, H1, self.patch_shape)


def _check_count_seed(n_pairs: Any, seed: Any) -> None:
    if isinstance(n_pairs, bool) or not isinstance(n_pairs, int) or n_pairs < 1:
        raise ValueError(f"n_pairs must be a positive integer, got {n_pairs!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


def _synthetic_files(folder: PathLike | None, split: str | None, name: str) -> tuple[Path, list[Path]]:
    root_p = _root(folder, "line_images")
    if split == "auto":
        split = "val" if (root_p / "val.txt").is_file() else None
    files = _list_images(root_p, split, name)
    if not files:
        raise DatasetNotFoundError(f"dataset {name!r}: no images in {root_p}")
    return root_p, files


def synthetic_homography(folder: PathLike | None = None, n_pairs: int = 100, seed: int = 0,
                         patch_shape: tuple[int, int] = (640, 480), split: str | None = "auto",
                         **homography_cfg: Any) -> list[EvalPair]:
    """Synthetic homography pairs from a folder of images (sampler of docs/reference.md §1.1).

    Pair ``k`` takes image ``order[k % n_images]`` (``order`` = a permutation drawn with ``seed``)
    and draws two patches with :func:`lightgluestick_lab.sampling.sample_homography_pair`
    seeded by ``(seed, k)``: the same arguments always give the same pairs. The patches are made
    again on each :meth:`EvalPair.images` call (float32 ``[ph, pw, C]`` in [0, 1]); no pixels are
    kept in memory.

    Args:
        folder: a folder of images (searched recursively). Default ``<data_root>/line_images``.
        n_pairs: number of pairs (>= 1).
        seed: the seed of the whole set.
        patch_shape: ``(W, H)`` of both patches.
        split: ``"auto"`` (use ``<folder>/val.txt`` when it exists: the validation images of
            ``line_images``, disjoint from training), None (every image), or a name ``S``
            (the images listed in ``<folder>/S.txt``).
        **homography_cfg: ``difficulty``, ``translation``, ``max_angle``, ``n_angles``, ``min_convexity``.
    """
    _check_count_seed(n_pairs, seed)
    _, files = _synthetic_files(folder, split, "synthetic_homography")
    pw, ph = (int(v) for v in patch_shape)
    order = np.random.default_rng(seed).permutation(len(files))
    pairs: list[EvalPair] = []
    for k in range(n_pairs):
        path = files[int(order[k % len(files)])]
        make = _SyntheticImages(path, (seed, k), (pw, ph), dict(homography_cfg))
        _, _, H = make()
        pairs.append(EvalPair(name=f"{k:04d}_{path.stem}", image0_path=None, image1_path=None,
                              H_0to1=np.asarray(H, dtype=np.float64),
                              meta={"source": path, "seed": (seed, k), "make": make}))
    return pairs


def _similarity_pairs(kind: str, name: str, folder, n_pairs, seed, patch_shape, split, cfg) -> list[EvalPair]:
    from lightgluestick.io import read_image_array

    _check_count_seed(n_pairs, seed)
    _, files = _synthetic_files(folder, split, name)
    pw, ph = (int(v) for v in patch_shape)
    order = np.random.default_rng(seed).permutation(len(files))
    key = "scale" if kind == "zoom" else "angle"
    pairs: list[EvalPair] = []
    for k in range(n_pairs):
        path = files[int(order[k % len(files)])]
        make = _SyntheticImages(path, (seed, k), (pw, ph), dict(cfg), kind=kind)
        h, w = read_image_array(path).shape[:2]  # the pixels of the pair are made again on demand
        H0, H1, value = make.params((w, h))
        Hm = H1 @ np.linalg.inv(H0)
        pairs.append(EvalPair(name=f"{k:04d}_{path.stem}", image0_path=None, image1_path=None,
                              H_0to1=Hm / Hm[2, 2],
                              meta={"source": path, "seed": (seed, k), "make": make, key: float(value)}))
    return pairs


def synthetic_large_scale(folder: PathLike | None = None, n_pairs: int = 20, seed: int = 0,
                          patch_shape: tuple[int, int] = (640, 480), split: str | None = "auto",
                          min_scale: float = 2.0, max_scale: float = 8.0) -> list[EvalPair]:
    """Large scale changes: view 1 is a region of view 0 that is ``s`` times smaller, scaled up (zoom in).

    ``s`` log-uniform in ``[min_scale, max_scale]`` (default 2x to 8x, linear), stored in
    ``meta["scale"]``; ``H_0to1 = diag(s, s, 1)`` plus a translation, the zoomed region inside view 0
    (:func:`lightgluestick_lab.sampling.sample_zoom_homographies`). Images, order, seeding and
    ``split`` as :func:`synthetic_homography` (default: the held-out ``val.txt`` scenes).
    """
    return _similarity_pairs("zoom", "synthetic_large_scale", folder, n_pairs, seed, patch_shape, split,
                             {"min_scale": min_scale, "max_scale": max_scale})


def synthetic_large_rotation(folder: PathLike | None = None, n_pairs: int = 20, seed: int = 0,
                             patch_shape: tuple[int, int] = (640, 480), split: str | None = "auto",
                             max_angle: float = 180.0) -> list[EvalPair]:
    """Large in-plane rotations: view 1 is view 0 rotated about the patch centre by ``angle``.

    ``angle`` uniform in ``[-max_angle, max_angle]`` degrees (default ±180, both directions), stored in
    ``meta["angle"]`` (``== degrees(atan2(H[1, 0], H[0, 0]))``); both views show the same source disc at
    the same magnification, without black borders
    (:func:`lightgluestick_lab.sampling.sample_rotation_homographies`). Images, order, seeding and
    ``split`` as :func:`synthetic_homography`.
    """
    return _similarity_pairs("rotation", "synthetic_large_rotation", folder, n_pairs, seed, patch_shape, split,
                             {"max_angle": max_angle})


DATASETS: dict[str, Callable[..., list[EvalPair]]] = {
    "hpatches": hpatches,
    "hpatches_illum_240x320": hpatches_illum_240x320,
    "oxford_affine": oxford_affine,
    "evd": evd,
    "line_matching_benchmark": line_matching_benchmark,
    "scannet_sample": scannet_sample,
    "synthetic_homography": synthetic_homography,
    "synthetic_large_scale": synthetic_large_scale,
    "synthetic_large_rotation": synthetic_large_rotation,
}
#: Loaders that draw pairs from images (``n_pairs`` and ``seed`` arguments).
SYNTHETIC_DATASETS = ("synthetic_homography", "synthetic_large_scale", "synthetic_large_rotation")


def load_dataset(name: str, root: PathLike | None = None, **kwargs: Any) -> list[EvalPair]:
    """``DATASETS[name](root, **kwargs)`` with a clear error for an unknown name."""
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; choose one of {', '.join(sorted(DATASETS))}")
    return DATASETS[name](root, **kwargs)


__all__ = [
    "EvalPair", "LineGT", "DATASETS", "DatasetNotFoundError", "load_dataset",
    "hpatches", "hpatches_illum_240x320", "oxford_affine", "evd", "scannet_sample",
    "line_matching_benchmark", "synthetic_homography", "synthetic_large_scale", "synthetic_large_rotation",
    "SYNTHETIC_DATASETS", "read_matrix", "read_segments", "read_line_groups",
    "HPATCHES_LARGE", "LMB_BROKEN_LSD",
]
