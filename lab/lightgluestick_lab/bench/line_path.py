"""``python -m lightgluestick_lab.bench line_path``: the cost of a line-path training step from cached trunk
states, for several ``k`` (layers trained), against the peer in the same run: the frozen-LightGlue step over
every layer (``lr_scaling: [[0, ["@lightglue"]]]``, the live path) on the same pairs.

``python -m lightgluestick_lab.bench line_path --recipe line_path_640 [--ks 1,3,9] [--batch 4] [--repeats 3]
[--threads 1]``

The recipe's ``train_cache`` and ``trunk_cache`` must exist (``train export``, ``train export-trunk``). Every
row times full optimiser steps (forward, losses, backward, Adam) on the same batch of pairs at their cached
keypoint budgets; the peer's batch holds the same pairs with their descriptors (from the training cache).
Prints a markdown table with wall and CPU seconds and the ratio to the peer, the CPU capability and the
load average.
"""

from __future__ import annotations

import argparse
import os
import warnings
from collections.abc import Sequence

import torch

__all__ = ["main"]


def _ks(text: str) -> list[int]:
    try:
        ks = sorted({int(v) for v in text.split(",") if v.strip()})
    except ValueError:
        raise argparse.ArgumentTypeError(f"--ks must be a comma list of layer counts, got {text!r}") from None
    if not ks or ks[0] < 1:
        raise argparse.ArgumentTypeError(f"--ks must be positive layer counts, got {text!r}")
    return ks


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def main(argv: Sequence[str] | None = None) -> int:
    from ..train.config import load_config
    from ..train.examples import collate
    from ..train.loop import Trainer
    from ..train.timing import timed
    from ..train.trunk import pair_example

    p = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench line_path", description=__doc__.splitlines()[0])
    p.add_argument("--recipe", default="line_path_640", help="recipe naming train_cache and trunk_cache")
    p.add_argument("--ks", type=_ks, default=[1, 3, 9], help="layers trained, comma list (each one of trunk_splits)")
    p.add_argument("--batch", type=_positive, default=4)
    p.add_argument("--repeats", type=_positive, default=3)
    p.add_argument("--threads", type=_positive, default=1)
    p.add_argument("overrides", nargs="*", help="config overrides key=value")
    args = p.parse_args(list(argv) if argv is not None else None)
    try:
        cfg = load_config(args.recipe, list(args.overrides) + ["progress=false", "val_cache=null", "device=cpu"])
    except ValueError as exc:
        p.error(str(exc))
    missing = [k for k in args.ks if k not in cfg.trunk_splits]
    if missing:
        p.error(f"--ks {missing} are not in the recipe's trunk_splits {cfg.trunk_splits}")
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        peer_tr = Trainer(load_config(None, {**cfg.to_dict(), "lr_scaling": [[0, ["@lightglue"]]], "line_path_layers": 0,
                                             "output_dir": tmp, "max_keypoints_range": None}))
        idx = list(range(args.batch))
        peer_batch = None
        singles = [pair_example(peer_tr.train_set, i, cfg.max_keypoints_range, cfg.seed) for i in idx]
        rows: dict[str, tuple] = {}
        nodes = None
        for k in args.ks:
            tr = Trainer(load_config(None, {**cfg.to_dict(), "line_path_layers": k, "output_dir": tmp}))
            batch = tr._prepare(collate([tr.train_set[i] for i in idx]))
            if peer_batch is None:  # the peer: the same pairs, padded alike, with their descriptors
                peer_batch = {key: v for key, v in batch.items() if not key.startswith("trunk_states")}
                for i in (0, 1):
                    desc = torch.zeros(batch[f"descriptors{i}"].shape)
                    for b, s in enumerate(singles):
                        n = s[f"descriptors{i}"].shape[1]
                        desc[b, :n] = s[f"descriptors{i}"][0]
                    peer_batch[f"descriptors{i}"] = desc
                nodes = (int(batch["keypoints0"].shape[1]), int(batch["lines_junc_idx0"].shape[1]))
            tr.train_step(batch)  # warm-up
            rows[f"line path, last {k} layer(s), from cached states"] = timed(
                lambda tr=tr, batch=batch: tr.train_step(batch), args.repeats)
        peer_tr.train_step(peer_batch)
        peer = timed(lambda: peer_tr.train_step(peer_batch), args.repeats)
    print(f"torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}, threads {args.threads}, "
          f"load average {os.getloadavg()[0]:.1f}; batch {args.batch} ({nodes[0]} node slots, {nodes[1]} line slots "
          f"after trimming), best of {args.repeats}")
    print("| training step | wall s | CPU s | wall / peer |")
    print("|---|---:|---:|---:|")
    print(f"| all {peer_tr.model.conf.n_layers} layers, LightGlue frozen, live (peer) | {peer[0]:.2f} | {peer[1]:.2f} | 1.00 |")
    for name, (w, c) in rows.items():
        print(f"| {name} | {w:.2f} | {c:.2f} | {w / peer[0]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
