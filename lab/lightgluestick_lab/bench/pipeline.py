"""``python -m lightgluestick_lab.bench pipeline``: median ms per stage for one 640×480 pair on CPU.

Stages: image load, line detection, wireframe (endpoint merge + assembly), features (detection and
junction description in one pass), matcher. The peer in the same run is the official-style
front-end choice with ``pytlsd`` as the line detector (when installed), so the LSD cost of both
detectors is reported side by side with their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch


def _pair(path0: str | None, path1: str | None):
    from lightgluestick.io import load_image
    from lightgluestick.paths import DEMO_PAIR

    ims = []
    for p in (path0 or DEMO_PAIR[0], path1 or DEMO_PAIR[1]):
        img, _ = load_image(p)
        img = torch.nn.functional.interpolate(img[None], size=(480, 640), mode="bilinear",
                                              antialias=True, align_corners=False)[0].clamp(0, 1)
        ims.append(img)
    return ims


def run(features: str = "aliked", lines: list[str] = ("opencv", "pytlsd"), repeats: int = 5,
        threads: int = 2, max_keypoints: int = 2048, max_lines: int = 250,
        image0: str | None = None, image1: str | None = None) -> str:
    from lightgluestick.pipeline import Pipeline

    torch.set_num_threads(threads)
    im0, im1 = _pair(image0, image1)
    pipes = {}
    for det in lines:
        try:
            pipes[det] = Pipeline(features=features, lines=det, max_keypoints=max_keypoints,
                                  max_lines=max_lines, device="cpu")
        except (ValueError, ImportError) as exc:
            print(f"skipping lines={det}: {exc}")
    if not pipes:
        raise SystemExit("no pipeline could be built")
    stats: dict[str, dict[str, list[float]]] = {d: {} for d in pipes}
    counts = {}
    for p in pipes.values():  # warm-up
        p.match(im0, im1)
    for _ in range(repeats):
        for det, p in pipes.items():  # interleaved, so that load changes hit both alike
            r = p.match(im0, im1)
            for k, v in r.timings_ms.items():
                stats[det].setdefault(k, []).append(v)
            counts[det] = (len(r.keypoints0), len(r.lines0), len(r.point_matches), len(r.line_matches))
    keys = ["load", "lines", "wireframe", "features", "matcher", "total"]
    head = "| stage | " + " | ".join(f"{d} (ms)" for d in pipes) + (" | pytlsd / opencv |" if len(pipes) == 2 else " |")
    rows = [f"CPU, {threads} threads, 640x480 pair, features={features}, max_keypoints={max_keypoints}, "
            f"max_lines={max_lines}, median of {repeats} (both images per stage)", "", head,
            "|---" * (len(pipes) + 1 + (len(pipes) == 2)) + "|"]
    for k in keys:
        med = [statistics.median(stats[d].get(k, [0.0])) for d in pipes]
        ratio = f" {med[1] / med[0]:.2f} |" if len(pipes) == 2 and med[0] > 0 else ""
        rows.append(f"| {k} | " + " | ".join(f"{m:.1f}" for m in med) + " |" + ratio)
    rows.append("")
    for d, (n, n_segments, pm, lm) in counts.items():
        rows.append(f"- lines={d}: {n} nodes and {n_segments} segments in image 0, {pm} point and {lm} line matches")
    return "\n".join(rows)


def run_real(pairs: list[str], repeats: int = 3, threads: int = 2, root: str | None = None) -> str:
    """Whole pipeline on real pairs at the defaults, against kornia ALIKED + LightGlue at its defaults.

    Ours: ``Pipeline()`` (every default: resize, keypoints, lines, weights, early exit, pruning),
    ``match(path0, path1)`` (decode, resize, LSD, wireframe, features, matcher). Peer: the same decoded
    and resized images, ``kornia.feature.ALIKED`` (the network and weights our front-end runs) at the
    same keypoint budget, then ``kornia.feature.LightGlue`` with its own defaults (depth 0.95, width
    0.99) and the LightGlue-ALIKED file: a keypoint-only pipeline, the cost a point+line pipeline is
    compared with. Both interleaved, median ms per pair.
    """
    import kornia.feature as KF

    from lightgluestick.pipeline import Pipeline

    from .matcher import kornia_lightglue, real_pair_sources

    torch.set_num_threads(threads)
    pipe = Pipeline()
    fe = pipe.frontend
    kdef = KF.LightGlue.default_conf
    lg = kornia_lightglue(depth_confidence=kdef["depth_confidence"], width_confidence=kdef["width_confidence"])

    def peer(path0, path1):
        feats = []
        for pth in (path0, path1):
            img, _ = fe.prepare(fe.load(pth)[0], pth)  # the same decoding, EXIF and resize as ours
            img = img.to(fe.device)
            f, _ = fe.extractor.extract(img)
            feats.append(f)
        d = {f"image{i}": {"keypoints": f.keypoints[None], "descriptors": f.descriptors[None],
                           "image_size": torch.tensor([f.image_size], dtype=torch.float32)}
             for i, f in enumerate(feats)}
        with torch.inference_mode():
            return lg(d), feats

    out = [f"CPU, {threads} threads (capability {torch.backends.cpu.get_cpu_capability()}), median of {repeats} "
           f"interleaved runs, ms per pair; ours: Pipeline() defaults (resize {fe.config.resize}, "
           f"{fe.config.max_keypoints} keypoints, {fe.config.max_lines} lines, depth "
           f"{pipe.matcher.conf.depth_confidence:g}, width {pipe.matcher.conf.width_confidence:g}); peer: kornia "
           "ALIKED + LightGlue (depth 0.95, width 0.99), keypoints only", "",
           "| pair | ours ms | kornia ALIKED+LightGlue ms | ours / peer | ours matches (points, lines) | peer matches |",
           "|---|---:|---:|---:|---:|---:|"]
    for which in pairs:
        name, a, b = real_pair_sources(which, root)
        pipe.match(a, b)  # warm-up
        peer(a, b)
        t_ours, t_peer = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            r = pipe.match(a, b)
            t1 = time.perf_counter()
            k, _ = peer(a, b)
            t2 = time.perf_counter()
            t_ours.append((t1 - t0) * 1e3)
            t_peer.append((t2 - t1) * 1e3)
        mo, mp = statistics.median(t_ours), statistics.median(t_peer)
        out.append(f"| {name} | {mo:.0f} | {mp:.0f} | {mo / mp:.2f} | {len(r.point_matches)}, {len(r.line_matches)} | "
                   f"{int((k['matches0'][0] >= 0).sum())} |")
    return "\n".join(out)


def main(argv=None) -> int:
    from lightgluestick.options import add_max_keypoints, add_max_lines

    ap = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench pipeline", description=__doc__)
    ap.add_argument("--features", default="aliked")
    ap.add_argument("--lines", default="opencv,pytlsd")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    add_max_keypoints(ap, 2048)
    add_max_lines(ap, 250)
    ap.add_argument("--image0")
    ap.add_argument("--image1")
    ap.add_argument("--pairs", default=None,
                    help="real pairs (demo,oxford,evd) at the Pipeline defaults against kornia ALIKED + LightGlue "
                         "at its defaults, instead of the 640x480 per-stage table")
    ap.add_argument("--root", default=None, help="data root for --pairs oxford/evd (default ../shared/data)")
    a = ap.parse_args(argv)
    if a.pairs is not None:
        from .matcher import REAL_PAIRS

        chosen = [x.strip() for x in a.pairs.split(",") if x.strip()]
        if not chosen or any(x not in REAL_PAIRS for x in chosen) or a.repeats < 1 or a.threads < 1:
            ap.error(f"--pairs: choose among {','.join(REAL_PAIRS)}; --repeats and --threads >= 1")
        print(run_real(chosen, a.repeats, a.threads, a.root))
        return 0
    print(run(a.features, [s for s in a.lines.split(",") if s], a.repeats, a.threads, a.max_keypoints,
              a.max_lines, a.image0, a.image1))
    return 0
