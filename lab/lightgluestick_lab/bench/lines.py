"""``python -m lightgluestick_lab.bench lines [--root ../shared/data]``: line detectors side by side.

On every image of ``oxford_affine`` (4 sequences x 6) and ``line_matching_benchmark`` (both images
of each pair), for OpenCV's LSD with the chosen preset (``"pytlsd_like"``), OpenCV's defaults
(``"opencv_default"``) and pytlsd (if installed):

* segments per image before the ranking rule (length >= 15 is part of the rule) and after it
  (``max_lines``, default 250);
* agreement with pytlsd: the fraction of a detector's segments whose two endpoints are both within
  1 px of the endpoints of some pytlsd segment (either direction), both in the package convention,
  unclipped; over all segments and over the top ``max_lines`` of each;
* median milliseconds per image (detection + ranking, from the uint8 image), the detectors
  interleaved image by image, threads pinned to 1, and the ratio to pytlsd measured in the same run.
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np

from lightgluestick.paths import data_root

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".ppm", ".pgm")


def image_sets(root: Path) -> dict[str, list[Path]]:
    sets = {}
    oxford = root / "oxford_affine"
    if oxford.is_dir():
        sets["oxford_affine"] = sorted(p for seq in sorted(oxford.iterdir()) if seq.is_dir()
                                       for p in seq.iterdir() if p.suffix.lower() in IMAGE_EXT)
    lmb = root / "line_matching_benchmark"
    if lmb.is_dir():
        sets["line_matching_benchmark"] = sorted(p for pair in sorted(lmb.iterdir()) if pair.is_dir()
                                                 for p in pair.iterdir() if p.suffix.lower() in IMAGE_EXT)
    return {k: v for k, v in sets.items() if v}


def agreement(a: np.ndarray, b: np.ndarray, tol: float = 1.0) -> float:
    """Fraction of segments of ``a`` [n, 2, 2] with both endpoints within ``tol`` of a segment of
    ``b`` [m, 2, 2], in either direction."""
    if len(a) == 0:
        return float("nan")
    if len(b) == 0:
        return 0.0
    hit = np.zeros(len(a), dtype=bool)
    step = max(1, (1 << 21) // len(b))
    for s in range(0, len(a), step):  # blocks of segments, bounded memory
        blk = a[s:s + step]
        fwd = np.linalg.norm(blk[:, None] - b[None], axis=-1).max(-1)
        rev = np.linalg.norm(blk[:, None] - b[None, :, ::-1], axis=-1).max(-1)
        hit[s:s + step] = (np.minimum(fwd, rev) <= tol).any(1)
    return float(hit.mean())


def main(argv=None) -> int:
    from lightgluestick.options import add_max_lines

    ap = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench lines", description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=None,
                    help="data root (default: $LIGHTGLUESTICK_DATA or ../shared/data)")
    add_max_lines(ap, 250)
    ap.add_argument("--limit", type=int, default=0, help="at most this many images per set (0: all)")
    args = ap.parse_args(argv)

    import cv2
    import torch

    from lightgluestick.lines.lsd import LineDetector

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    root = args.root if args.root is not None else data_root()
    sets = image_sets(root)
    if not sets:
        print(f"error: no oxford_affine or line_matching_benchmark images under {root}")
        return 2
    has_pytlsd = importlib.util.find_spec("pytlsd") is not None
    configs = {
        "opencv (preset pytlsd_like, default)": dict(method="opencv", preset="pytlsd_like"),
        "opencv (cv2 defaults)": dict(method="opencv", preset="opencv_default"),
    }
    if has_pytlsd:
        configs["pytlsd 0.0.2"] = dict(method="pytlsd")
    dets = {name: LineDetector(max_lines=args.max_lines, clip=False, **cfg) for name, cfg in configs.items()}
    all_dets = {name: LineDetector(max_lines=None, clip=False, **cfg) for name, cfg in configs.items()}

    rows = []
    for set_name, paths in sets.items():
        if args.limit:
            paths = paths[: args.limit]
        stats = {name: {"before": [], "after": [], "agree": [], "agree_top": [], "ms": []} for name in configs}
        for path in paths:
            gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if gray is None:
                print(f"warning: cannot read {path}")
                continue
            out_all, out_top = {}, {}
            for name, det in dets.items():  # interleaved: every detector on this image, then the next
                t0 = time.perf_counter()
                top = det(gray)
                stats[name]["ms"].append((time.perf_counter() - t0) * 1e3)
                raw = all_dets[name].detect_raw(gray)
                stats[name]["before"].append(len(raw))
                stats[name]["after"].append(len(top))
                out_top[name] = top.segments.numpy()
                out_all[name] = all_dets[name](gray).segments.numpy()
            if has_pytlsd:
                ref_all, ref_top = out_all["pytlsd 0.0.2"], out_top["pytlsd 0.0.2"]
                for name in configs:
                    if name != "pytlsd 0.0.2":
                        stats[name]["agree"].append(agreement(out_all[name], ref_all))
                        stats[name]["agree_top"].append(agreement(out_top[name], ref_top))
        ref_ms = np.median(stats["pytlsd 0.0.2"]["ms"]) if has_pytlsd else float("nan")
        for name in configs:
            st = stats[name]
            ms = float(np.median(st["ms"]))
            rows.append((set_name, name, len(st["ms"]), float(np.median(st["before"])), float(np.median(st["after"])),
                         float(np.mean(st["agree"])) if st["agree"] else float("nan"),
                         float(np.mean(st["agree_top"])) if st["agree_top"] else float("nan"),
                         ms, ms / ref_ms if has_pytlsd else float("nan")))

    print(f"\nLine detectors, max_lines={args.max_lines}, min_length=15, 1 thread "
          f"(OpenCV {cv2.__version__}; agreement: both endpoints within 1 px of a pytlsd segment)\n")
    print("| image set | detector | images | segments before rule (median) | after rule (median) "
          "| agree w/ pytlsd, all | agree w/ pytlsd, top-k | median ms / image | ms ratio vs pytlsd |")
    print("|---|---|---|---|---|---|---|---|---|")

    def fmt(v, spec):
        return "—" if v != v else format(v, spec)

    for set_name, name, n, before, after, ag, agt, ms, ratio in rows:
        print(f"| {set_name} | {name} | {n} | {before:.0f} | {after:.0f} | {fmt(ag, '.1%')} | {fmt(agt, '.1%')} "
              f"| {ms:.1f} | {fmt(ratio, '.2f')} |")
    if not has_pytlsd:
        print("\npytlsd is not installed: no agreement column (pip install 'lightgluestick[pytlsd]').")
    return 0
