"""``lightgluestick train fit`` (layer 6): a recipe (and overrides) or a checkpoint to resume, then
:meth:`~lightgluestick_lab.train.loop.Trainer.fit`. One process or many (``torchrun --nproc_per_node=G -m
lightgluestick.cli train fit ...``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from .checkpoint import read_train_checkpoint
from .config import DEFAULT_RECIPE, config_help, load_config, parse_overrides
from .loop import Trainer


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick train fit [--recipe cpu|gpu|FILE] [--resume PATH|auto] [key=value ...]``;
    every training setting is a :class:`~lightgluestick_lab.train.config.TrainConfig` field, given by the
    recipe or a ``key=value`` override."""
    p.epilog = config_help()
    p.add_argument("--recipe", default=None, help=f"shipped recipe name (cpu, gpu) or a YAML file (None: {DEFAULT_RECIPE}, "
                                                  "or the resumed run's config)")
    p.add_argument("--resume", default=None, help="training checkpoint to continue, or 'auto' (OUTPUT_DIR/last.pt when it exists, else a new run)")
    p.add_argument("--output-dir", default=None, help="overrides output_dir (None: the recipe's)")
    p.add_argument("--init-from", default=None,
                   help="a candidate file (train candidate) whose parameters start a new run, with a fresh optimiser "
                        "(same as init_from=FILE; add lr_warmup=N for a warm-up)")
    p.add_argument("overrides", nargs="*", help="config overrides key=value (YAML values)")


def init_from_override(path: str) -> str:
    """The ``init_from=PATH`` override of an ``--init-from`` option; ValueError when the file is missing."""
    if not Path(path).is_file():
        raise ValueError(f"--init-from: candidate file not found: '{path}'")
    return f"init_from={path}"


def run(args: argparse.Namespace) -> int:
    """``lightgluestick train fit``: trains, prints one summary line; bad input raises ValueError."""
    overrides = list(args.overrides)
    if args.output_dir:
        overrides.append(f"output_dir={args.output_dir}")
    if args.init_from:
        if args.resume:
            raise ValueError("--init-from starts a new run: it does not go with --resume")
        overrides.append(init_from_override(args.init_from))
    resume = args.resume
    if resume is not None:
        if resume == "auto":
            base = load_config(args.recipe or DEFAULT_RECIPE, overrides)
            resume = str(Path(base.output_dir) / "last.pt")
            if not Path(resume).is_file():  # nothing to continue yet: the same command starts the run
                print(f"train fit: no '{resume}' yet, starting a new run", file=sys.stderr)
                resume = None
        if resume is not None and not Path(resume).is_file():
            raise ValueError(f"checkpoint to resume not found: '{resume}'")
    if resume is not None:
        stored = read_train_checkpoint(resume)
        if args.recipe:
            cfg = load_config(args.recipe, overrides)
        else:
            values = dict(stored["config"])
            values.update(parse_overrides(overrides))
            cfg = load_config(None, values)
    else:
        cfg = load_config(args.recipe or DEFAULT_RECIPE, overrides)
    trainer = Trainer(cfg)
    if resume is not None:
        trainer.load(resume)
    result = trainer.fit()
    if trainer.dist.is_main:
        best = result["best"]
        how = f"stopped by max_seconds={cfg.max_seconds:g} at" if result.get("stopped_by_time") else "done:"
        print(f"{how} {result['step']} steps; best line AP {best.get('line_ap', float('nan')):.4f} "
              f"at step {best.get('step')}; outputs in {cfg.output_dir}")
    if trainer.dist.enabled and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
    return 0


__all__ = ["add_arguments", "init_from_override", "run"]
