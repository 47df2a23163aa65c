"""Training cost on this machine: export seconds per pair, training seconds per step.

``python -m lightgluestick.train.timing [--threads 2] [--batch 4] [--max-keypoints 512] [--max-lines 250]``

Prints one markdown table. Every row is timed in the same run as the peer row (the matcher's
inference forward on the same batch), and the ratio to the peer is printed, so numbers taken on a
loaded machine stay comparable. CPU seconds (``time.process_time``) are printed too: with several
threads on a busy machine they include spinning threads.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path
from typing import List, Optional, Sequence

import torch

__all__ = ["main"]


def _timed(fn, repeats: int):
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus)


def main(argv: Optional[Sequence[str]] = None) -> int:
    from .dataset import CachedPairs, make_pipeline
    from .examples import collate
    from .export import export_split
    from .config import load_config
    from .loop import Trainer

    p = argparse.ArgumentParser(prog="python -m lightgluestick.train.timing", description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--pairs", type=int, default=None, help="pairs to export (default: the batch size)")
    p.add_argument("--max-keypoints", type=int, default=512)
    p.add_argument("--max-lines", type=int, default=250)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--images", default=None, help="images (default: the CPU recipe's train_images)")
    p.add_argument("--device", default="cpu")
    args = p.parse_args(list(argv) if argv is not None else None)
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore")
    n_pairs = args.pairs or args.batch
    with tempfile.TemporaryDirectory() as tmp:
        over = dict(train_cache=str(Path(tmp) / "t.h5"), val_cache=None, n_train_pairs=n_pairs,
                    max_keypoints=args.max_keypoints, max_lines=args.max_lines, batch_size=args.batch,
                    num_threads=args.threads, device=args.device, output_dir=tmp, progress=False)
        if args.images:
            over["train_images"] = args.images
        cfg = load_config("cpu", over)
        pipe = make_pipeline(cfg, args.device)
        t, c = time.perf_counter(), time.process_time()
        export_split(cfg, "train", pipeline=pipe, progress=False)
        export = ((time.perf_counter() - t) / n_pairs, (time.process_time() - c) / n_pairs)
        tr = Trainer(cfg)
        ds = CachedPairs(cfg.train_cache)
        batch = tr._prepare(collate([ds[i % len(ds)] for i in range(args.batch)]))
        tr.train_step(batch)  # warm-up

        def peer():
            tr.model.eval()
            with torch.no_grad():
                tr.model(batch)
            tr.model.train()

        peer_t = _timed(peer, args.repeats)
        step_t = _timed(lambda: tr.train_step(batch), args.repeats)
        nodes = int(batch["keypoints0"].shape[1])
    rows: List[tuple] = [
        (f"matcher inference forward, batch {args.batch} (peer)", peer_t),
        (f"training step, batch {args.batch} (all layers + backward + Adam)", step_t),
        ("export, per pair (2 views: ALIKED + LSD + wireframe, GT)", export),
    ]
    print(f"threads {args.threads}, device {args.device}, {args.max_keypoints} keypoints + {args.max_lines} lines "
          f"({nodes} node slots after trimming), best of {args.repeats}")
    print("| what | wall s | CPU s | wall / peer |")
    print("|---|---:|---:|---:|")
    for name, (w, c) in rows:
        print(f"| {name} | {w:.2f} | {c:.2f} | {w / peer_t[0]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
