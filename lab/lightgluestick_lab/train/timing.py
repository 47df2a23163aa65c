"""Training cost on this machine: export seconds per pair, training seconds per step.

``python -m lightgluestick_lab.train.timing [--threads 2] [--batch 4] [--max-keypoints 512] [--max-lines 250]
[--variants all,frozen,distill,lowlr]``

Prints markdown tables. Every row is timed in the same run as the peer row (the matcher's
inference forward on the same batch), and the ratio to the peer is printed, so numbers taken on a
loaded machine stay comparable. CPU seconds (``time.process_time``) are printed too: with several
threads on a busy machine they include spinning threads.

``--variants`` adds one table of the training step split into its phases (forward = the student's
forward with all layers, the teacher's forward for ``distill``, and the losses; backward; optimiser =
gradient norm + Adam) for the training variants: ``all`` (every layer at lr), ``frozen`` (LightGlue's
layers at lr factor 0), ``distill`` (``all`` + the distillation term), ``lowlr`` (LightGlue's layers at 0.1).
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch

__all__ = ["main", "step_phases", "timed", "VARIANTS"]


def timed(fn, repeats: int):
    """Best wall and CPU seconds of ``repeats`` calls of ``fn``."""
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus)


#: the training variants as config overrides
VARIANTS = {"all": {}, "frozen": {"lr_scaling": [[0, ["@lightglue"]]]}, "distill": {"distill_weight": 1.0},
            "lowlr": {"lr_scaling": [[0.1, ["@lightglue"]]]}}


def step_phases(tr, batch) -> dict[str, float]:
    """Wall seconds of one training step of ``tr`` (a :class:`~lightgluestick_lab.train.loop.Trainer`) on a
    prepared ``batch``, by phase: ``forward`` (student, teacher, losses), ``backward``, ``optimiser``.
    The same calls as ``Trainer.train_step`` (CPU, no AMP), timed apart; it steps the optimiser."""
    from .loss import add_distillation, matcher_loss

    cfg = tr.cfg
    tr.model.train()
    t0 = time.perf_counter()
    tr.optimizer.zero_grad(set_to_none=True)
    pred = tr.net(batch, return_all_layers=True)
    teacher_pred = tr.teacher(batch) if tr.teacher is not None else None
    losses = matcher_loss(pred, batch, balance=cfg.nll_balancing)
    if teacher_pred is not None:
        losses = add_distillation(losses, pred, teacher_pred, batch, cfg.distill_weight)
    loss = losses["total"].mean()
    t1 = time.perf_counter()
    loss.backward()
    t2 = time.perf_counter()
    torch.nn.utils.clip_grad_norm_([q for q in tr.model.parameters() if q.requires_grad], float("inf"))
    tr.optimizer.step()
    t3 = time.perf_counter()
    return {"forward": t1 - t0, "backward": t2 - t1, "optimiser": t3 - t2, "step": t3 - t0}


def main(argv: Sequence[str] | None = None) -> int:
    from lightgluestick.options import add_device

    from .config import load_config
    from .dataset import CachedPairs, make_pipeline
    from .examples import collate
    from .export import export_split
    from .loop import Trainer

    p = argparse.ArgumentParser(prog="python -m lightgluestick_lab.train.timing", description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--pairs", type=int, default=None, help="pairs to export (default: the batch size)")
    p.add_argument("--max-keypoints", type=int, default=512)
    p.add_argument("--max-lines", type=int, default=250)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--images", default=None, help="images (default: the CPU recipe's train_images)")
    add_device(p, "cpu")
    p.add_argument("--variants", default=None, help=f"comma list of {sorted(VARIANTS)}: the step by phase for each")
    p.add_argument("--init", default=None, help="the model to train (default: the CPU recipe's init)")
    args = p.parse_args(list(argv) if argv is not None else None)
    variants = [v for v in (args.variants or "").split(",") if v]
    bad = sorted(set(variants) - set(VARIANTS))
    if bad:
        p.error(f"unknown variants {bad}; known: {sorted(VARIANTS)}")
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore")
    n_pairs = args.pairs or args.batch
    with tempfile.TemporaryDirectory() as tmp:
        over = dict(train_cache=str(Path(tmp) / "t.h5"), val_cache=None, n_train_pairs=n_pairs,
                    max_keypoints=args.max_keypoints, max_lines=args.max_lines, batch_size=args.batch,
                    num_threads=args.threads, device=args.device, output_dir=tmp, progress=False)
        if args.images:
            over["train_images"] = args.images
        if args.init:
            over["init"] = args.init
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

        peer_t = timed(peer, args.repeats)
        step_t = timed(lambda: tr.train_step(batch), args.repeats)
        nodes = int(batch["keypoints0"].shape[1])
        phases = {}
        for v in variants:
            tv = Trainer(load_config("cpu", {**over, **VARIANTS[v]}))
            step_phases(tv, batch)  # warm-up
            runs = [step_phases(tv, batch) for _ in range(args.repeats)]
            phases[v] = {k: min(r[k] for r in runs) for k in runs[0]}
            del tv
    rows: list[tuple] = [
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
    if phases:
        print()
        print(f"training step by phase, batch {args.batch}, wall s (best of {args.repeats}; step / peer in the last column)")
        print("| variant | forward | backward | optimiser | step | step / peer |")
        print("|---|---:|---:|---:|---:|---:|")
        for v, ph in phases.items():
            print(f"| {v} | {ph['forward']:.2f} | {ph['backward']:.2f} | {ph['optimiser']:.3f} | {ph['step']:.2f} | "
                  f"{ph['step'] / peer_t[0]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
