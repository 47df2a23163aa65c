"""A timed sitting (layer 6): ``lightgluestick train sitting --recipe R --seconds S --out CANDIDATE``.

One prepared command for a machine lent for a fixed time (a CUDA device, or a CPU) that trains a
line-path recipe (``line_path_layers > 0``) and leaves a candidate file behind:

1. the caches the recipe names (the training cache and its trunk states) must exist; with ``--build`` the
   missing ones are made first (``train export`` with one worker per CPU core, ``train export-trunk`` on
   the recipe's device), and their time counts against ``--seconds``; no validation pass is run (the CPU
   calibrates the candidate on its validation pairs), so no validation cache is needed;
2. ``--probe`` training steps of a throwaway run measure the step cost on this machine;
3. the steps the remaining time buys are planned (:func:`plan_steps`), with the lr shape of the CPU
   recipes scaled to them: flat for the first half, then divided by 10 every third of the run;
4. the run trains with ``max_seconds`` as a hard stop (a slower stretch cannot overrun the lease) and
   writes ``OUTPUT_DIR/last.pt``;
5. its candidate (:func:`~lightgluestick_lab.train.candidate.save_candidate`) is written to ``--out`` with the
   plan in its meta.

The CPU then calibrates and gates the candidate as any other (docs/training.md, "A timed sitting").
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

__all__ = ["plan_steps", "probe_step_seconds", "run_sitting", "add_arguments", "run"]

#: seconds kept back from the budget for writing the checkpoint and the candidate
RESERVE_S = 30.0


def plan_steps(seconds: float, step_seconds: float, steps_per_epoch: int, reserve: float = RESERVE_S) -> dict[str, Any]:
    """The run that ``seconds`` buy at ``step_seconds`` a step.

    Args:
        seconds: time left for training.
        step_seconds: the measured cost of one training step.
        steps_per_epoch: steps of one pass over the training pairs.
        reserve: seconds kept back for writing the outputs.

    Returns:
        ``max_steps`` (at least 1), ``epochs`` (enough passes for them), ``lr_decay_start`` (half the steps)
        and ``lr_exp_div_10`` (a third of the steps), for ``lr_unit: step``; ValueError when not even one
        step fits.
    """
    for name, v in (("seconds", seconds), ("step_seconds", step_seconds), ("reserve", reserve)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    if step_seconds <= 0:
        raise ValueError(f"step_seconds must be positive, got {step_seconds!r}")
    if isinstance(steps_per_epoch, bool) or not isinstance(steps_per_epoch, int) or steps_per_epoch < 1:
        raise ValueError(f"steps_per_epoch must be a positive integer, got {steps_per_epoch!r}")
    n = int((seconds - reserve) // step_seconds)
    if n < 1:
        raise ValueError(f"{seconds:.0f} s leave no time for a step of {step_seconds:.1f} s "
                         f"(with {reserve:.0f} s kept for writing): give more --seconds")
    return {"max_steps": n, "epochs": max(1, math.ceil(n / steps_per_epoch)), "lr_unit": "step",
            "lr_decay_start": max(1, n // 2), "lr_exp_div_10": max(1.0, n / 3.0)}


def probe_step_seconds(cfg, steps: int) -> tuple[float, int]:
    """``(seconds, steps_per_epoch)``: the median cost of a training step of ``cfg`` over ``steps`` steps of a
    throwaway run (its first step, which pays for allocations and kernel selection, left out), and the
    steps of one pass over its training pairs."""
    from .config import load_config
    from .loop import Trainer

    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 2:
        raise ValueError(f"probe steps must be an integer >= 2, got {steps!r}")
    with tempfile.TemporaryDirectory(prefix="lgs-probe-") as tmp:
        probe = load_config(None, {**cfg.to_dict(), "output_dir": tmp, "max_steps": steps, "max_seconds": None,
                                   "tensorboard": False, "progress": False})
        trainer = Trainer(probe)
        times = []
        for batch in trainer.batches():
            if trainer.device.type == "cuda":
                torch.cuda.synchronize(trainer.device)
            t0 = time.perf_counter()
            trainer.train_step(batch)
            if trainer.device.type == "cuda":
                torch.cuda.synchronize(trainer.device)
            times.append(time.perf_counter() - t0)
    return float(statistics.median(times[1:])), int(trainer.steps_per_epoch)


def _build_caches(cfg, progress: bool) -> None:
    import os

    from lightgluestick.frontend import resolve_device

    from .checkpoint import build_model
    from .dataset import CachedPairs
    from .export import export_split
    from .trunk import export_trunk

    if not Path(cfg.train_cache).is_file():
        export_split(cfg, "train", progress=progress, workers=max(1, os.cpu_count() or 1))
    model = build_model(cfg).to(resolve_device(None if cfg.device == "auto" else cfg.device))
    export_trunk(CachedPairs(cfg.train_cache), model, cfg.trunk_cache, cfg.trunk_splits, cfg.max_keypoints_range,
                 cfg.seed, cfg.trunk_dtype, progress=progress, n_pairs=cfg.trunk_pairs)


def _check_caches(cfg) -> None:
    missing = []
    if not Path(cfg.train_cache).is_file():
        missing.append(f"training cache '{cfg.train_cache}' (train export)")
    if not (Path(cfg.trunk_cache) / "config.json").is_file():
        missing.append(f"trunk states '{cfg.trunk_cache}' (train export-trunk)")
    if missing:
        raise ValueError("missing " + " and ".join(missing) + ": make them first, or add --build")


def run_sitting(cfg, seconds: float, out: Path, probe: int = 5, build: bool = False,
                progress: bool = True) -> dict[str, Any]:
    """Steps 1-5 of the module docstring; returns the plan, the steps done and the candidate's path."""
    from .candidate import save_candidate
    from .checkpoint import model_from_train_checkpoint, read_train_checkpoint
    from .config import load_config
    from .loop import Trainer

    t_begin = time.perf_counter()
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a positive number, got {seconds!r}")
    if (Path(cfg.output_dir) / "last.pt").exists():  # a new run would replace an earlier run's checkpoint and log
        raise ValueError(f"output_dir '{cfg.output_dir}' holds a run already (last.pt): give another output_dir=")
    if not cfg.line_path_layers:
        raise ValueError("a sitting trains a line-path recipe: set line_path_layers (e.g. --recipe line_path_gpu)")
    # no validation pass: the CPU calibrates and gates the candidate on its own validation pairs
    cfg = load_config(None, {**cfg.to_dict(), "val_cache": None, "val_images": None})
    if build:
        _build_caches(cfg, progress)
    _check_caches(cfg)
    step_s, spe = probe_step_seconds(cfg, probe)
    left = seconds - (time.perf_counter() - t_begin)
    plan = plan_steps(left, step_s, spe)
    run_cfg = load_config(None, {**cfg.to_dict(), **plan, "max_seconds": max(1.0, left - RESERVE_S)})
    result = Trainer(run_cfg).fit()
    last = Path(run_cfg.output_dir) / "last.pt"
    st = read_train_checkpoint(last)
    model = model_from_train_checkpoint(st)
    meta = {"recipe": run_cfg.to_dict(), "step": int(st["step"]),
            "sitting": {"seconds": float(seconds), "probe_step_s": step_s, "planned_steps": plan["max_steps"],
                        "device": str(run_cfg.device), "stopped_by_time": bool(result.get("stopped_by_time"))}}
    save_candidate(model, run_cfg.line_path_layers, out, meta)
    return {"plan": plan, "step_seconds": step_s, "steps": int(st["step"]), "out": out,
            "stopped_by_time": bool(result.get("stopped_by_time")), "wall_s": time.perf_counter() - t_begin}


# ------------------------------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick train sitting --recipe R --seconds S --out FILE [--build] [key=value ...]``."""
    from .config import config_help

    p.epilog = config_help()
    p.add_argument("--recipe", default="line_path_gpu", help="a line-path recipe (name or YAML file)")
    p.add_argument("--seconds", type=float, required=True, help="the whole run's wall-clock budget (--build included)")
    p.add_argument("--out", required=True, help="the candidate file to write")
    p.add_argument("--init-from", default=None, help="a candidate file to start from (fresh optimiser)")
    p.add_argument("--probe", type=int, default=5, help="training steps measured before planning")
    p.add_argument("--build", action="store_true", help="make the missing caches first (counts against --seconds)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("overrides", nargs="*", help="config overrides key=value")


def run(args: argparse.Namespace) -> int:
    """``lightgluestick train sitting``: one summary line on stdout; bad input raises ValueError."""
    from .config import load_config

    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ValueError(f"--seconds must be a positive number, got {args.seconds!r}")
    out = Path(args.out)
    if out.is_dir():
        raise ValueError(f"--out '{out}' is a folder")
    overrides = list(args.overrides)
    if args.init_from:
        from .fit import init_from_override

        overrides.append(init_from_override(args.init_from))
        if Path(args.init_from).resolve() == out.resolve():
            raise ValueError(f"--out '{out}' is the --init-from file")
    if args.no_progress:
        overrides.append("progress=false")
    cfg = load_config(args.recipe, overrides)
    res = run_sitting(cfg, args.seconds, out, probe=args.probe, build=args.build, progress=not args.no_progress)
    how = "stopped by the clock" if res["stopped_by_time"] else "as planned"
    print(f"sitting: {res['steps']} of {res['plan']['max_steps']} planned steps ({how}; {res['step_seconds']:.2f} s "
          f"a step), candidate in '{out}' ({res['wall_s']:.0f} s)")
    return 0
