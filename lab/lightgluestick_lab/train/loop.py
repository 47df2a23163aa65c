"""The training loop (layer 6; docs/reference.md §1.2, §1.4): Adam, the exponential lr rule, deep supervision.

One process or many (``torchrun --nproc_per_node=G -m lightgluestick.cli train fit ...``: DDP, one GPU per
process, the global batch divided among them, only rank 0 logs, validates and saves).

Per step: zero_grad -> forward with ``return_all_layers`` -> ``mean(total)`` -> backward (GradScaler with
float16 AMP on CUDA) -> optional gradient clipping -> a step whose gradients are not finite is skipped
(the reference skips NaN losses) -> lr schedule. The data order of epoch ``e`` is a permutation seeded
by ``seed + e``, so a run resumed from a checkpoint continues with exactly the batches, weights,
optimiser moments and lr of the uninterrupted run.

Outputs in ``output_dir``: ``last.pt`` / ``best.pt`` (training checkpoints: config, model, optimiser,
scheduler, scaler, step, RNG states), ``best_weights.pth`` (the best model in the package's fp16 format,
:func:`lightgluestick.matching.checkpoints.save_checkpoint`), ``train_log.csv``, ``val_log.csv``,
``config.yaml`` and, when the ``tensorboard`` package is installed, TensorBoard events in ``tb/``.

The optimiser and lr rule: :mod:`.optim`; checkpoints, RNG states, the initial model: :mod:`.checkpoint`;
the command ``train fit``: :mod:`.fit`.
"""

from __future__ import annotations

import copy
import csv
import math
import os
import random
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler
from torch.utils.data.distributed import DistributedSampler

from lightgluestick.durable import replace_durably
from lightgluestick.pipeline import resolve_device

from .budget import apply_keypoint_budget, batch_budget, check_cache_budget
from .checkpoint import TRAIN_FORMAT, build_model, read_train_checkpoint, rng_state, set_rng_state
from .config import TrainConfig
from .dataset import CachedPairs, OnlineExamples, make_pipeline
from .distill import Teacher
from .examples import collate, to_device
from .loss import add_distillation, matcher_loss, matcher_val_loss
from .optim import ExpLR, lr_factors, param_groups

__all__ = ["Trainer"]

_ALL_KEYS = ("all_log_assignment", "all_line_log_assignment", "all_confidence_logits0", "all_confidence_logits1")


# ------------------------------------------------------------------------------------------ data order
class _ListSampler(Sampler):
    def __init__(self, indices: list[int]):
        self.indices = indices

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def _set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


class _Dist:
    """torchrun environment (rank 0 of 1 without it)."""

    def __init__(self):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.enabled = self.world > 1
        self.is_main = self.rank == 0

    def init(self, device: torch.device) -> None:
        if self.enabled and not torch.distributed.is_initialized():
            backend = "nccl" if device.type == "cuda" else "gloo"
            torch.distributed.init_process_group(backend=backend, init_method="env://")

    def barrier(self) -> None:
        if self.enabled:
            torch.distributed.barrier()


# ------------------------------------------------------------------------------------------ trainer
class Trainer:
    """Runs a :class:`TrainConfig`.

    Args:
        cfg: the validated config.
        train_set, val_set: datasets overriding the config's caches / images (tests, notebooks).
        model: a matcher overriding ``cfg.init``.
        pipeline: a front-end for online extraction (default: :func:`make_pipeline`).
    """

    def __init__(self, cfg: TrainConfig, train_set: Dataset | None = None, val_set: Dataset | None = None,
                 model: torch.nn.Module | None = None, pipeline=None):
        self.cfg = cfg
        self.dist = _Dist()
        if cfg.device == "auto":
            dev = f"cuda:{self.dist.local_rank}" if torch.cuda.is_available() else "cpu"
        else:
            dev = cfg.device
        try:
            self.device = resolve_device(dev)
        except ValueError as exc:  # one line naming the config key, not torch's raw message
            raise ValueError(f"device={cfg.device}: {exc}") from None
        if self.device.type == "cuda":
            torch.cuda.set_device(self.device)
            torch.backends.cudnn.benchmark = True  # as the reference (§1.2)
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        self.dist.init(self.device)
        if cfg.batch_size % self.dist.world:
            raise ValueError(f"batch_size {cfg.batch_size} is not divisible by the {self.dist.world} processes")
        self.local_batch = cfg.batch_size // self.dist.world
        _set_seed(cfg.seed)

        self.online = None
        if train_set is None and not cfg.line_path_layers:
            train_set = self._dataset("train")
        if val_set is None and (cfg.val_images if cfg.online else cfg.val_cache):
            val_set = self._dataset("val")
        if cfg.max_keypoints_range and train_set is not None:  # the cache must hold the largest per-batch budget
            check_cache_budget(train_set, cfg.max_keypoints_range[1])
        if cfg.online:
            self.online = OnlineExamples(pipeline if pipeline is not None else make_pipeline(cfg, str(self.device)))

        self.model = (model if model is not None else build_model(cfg)).to(self.device)
        self.model.train()
        if cfg.init_from:
            from .candidate import load_candidate

            load_candidate(self.model, cfg.init_from)
        self.start_layer = 0  # the layer the batches' trunk states enter (line_path_layers > 0)
        if cfg.line_path_layers:
            from .trunk import TrunkPairs, check_trunk_identity, trunk_fingerprint

            self.start_layer = int(self.model.conf.n_layers) - int(cfg.line_path_layers)
            check_trunk_identity(self.model, self.start_layer)
            if train_set is None:
                train_set = TrunkPairs(cfg.trunk_cache, self.start_layer, cfg.input_dim,
                                       trunk_fingerprint(self.model, self.start_layer))
        # distillation: a frozen copy of the initialisation (before any step or resume), run without lines
        self.train_set, self.val_set = train_set, val_set
        self.teacher = Teacher(copy.deepcopy(self.model)) if cfg.distill_weight > 0 else None
        self.param_factors = lr_factors(self.model, cfg.lr_scaling)
        if cfg.line_path_layers:  # only the line path of the last layers trains
            from .trunk import line_path_parameters

            trainable = set(line_path_parameters(self.model, cfg.line_path_layers))
            self.param_factors = {n: (f if n in trainable else 0.0) for n, f in self.param_factors.items()}
        for name, prm in self.model.named_parameters():
            if self.param_factors[name] == 0.0:
                prm.requires_grad_(False)  # frozen: before DDP wraps the model, so it skips them
        self.net = self.model
        if self.dist.enabled:
            kw = {"device_ids": [self.device.index]} if self.device.type == "cuda" else {}
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, find_unused_parameters=cfg.ddp_find_unused_parameters, **kw)
        self.optimizer = torch.optim.Adam(param_groups(self.model, self.param_factors, cfg.lr),
                                          lr=cfg.lr)  # torch defaults (§1.2)

        n_per_rank = len(self.train_set) // self.dist.world
        self.steps_per_epoch = n_per_rank // self.local_batch
        if self.steps_per_epoch < 1:
            raise ValueError(f"{len(self.train_set)} training pairs cannot fill one batch of {cfg.batch_size}")
        total = cfg.epochs * self.steps_per_epoch
        self.total_steps = min(total, cfg.max_steps) if cfg.max_steps else total
        lrp = cfg.lr_params(self.steps_per_epoch, cfg.epochs * self.steps_per_epoch)
        self.lr_rule = ExpLR(lrp["start"], lrp["exp_div_10"], lrp["steps_per_unit"], cfg.lr_schedule == "exp",
                             warmup=cfg.lr_warmup)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, self.lr_rule)
        use_amp = bool(cfg.amp) and self.device.type == "cuda"
        self.amp_dtype = torch.float16 if cfg.amp_dtype == "float16" else torch.bfloat16
        self.use_amp = use_amp
        self.scaler = torch.amp.GradScaler("cuda", enabled=use_amp and self.amp_dtype == torch.float16)
        self.step = 0
        self.best = {"line_ap": -math.inf, "step": -1}
        self.out = Path(cfg.output_dir)
        self._writer = None
        self._csv_ready = set()
        self._start_step = 0

    # ---- data ----------------------------------------------------------------------------------
    def _dataset(self, split: str) -> Dataset:
        cfg = self.cfg
        if cfg.online:
            from .data import HomographyPairs, pairs_options

            src = cfg.train_images if split == "train" else cfg.val_images
            n = cfg.n_train_pairs if split == "train" else cfg.n_val_pairs
            if src is None:
                raise ValueError(f"online {split} data needs {split}_images")
            return HomographyPairs(src, n_pairs=n, seed=cfg.data_seed + (0 if split == "train" else 1),
                                   resample_each_epoch=cfg.resample_each_epoch and split == "train",
                                   **pairs_options(cfg))
        path = cfg.train_cache if split == "train" else cfg.val_cache
        if path is None:
            raise ValueError(f"no {split} cache configured")
        return CachedPairs(path)

    def epoch_indices(self, epoch: int) -> list[int]:
        """This rank's sample order of ``epoch`` (whole batches only)."""
        sampler = DistributedSampler(self.train_set, num_replicas=self.dist.world, rank=self.dist.rank,
                                     shuffle=True, seed=self.cfg.seed, drop_last=True)
        sampler.set_epoch(epoch)
        idx = list(iter(sampler))
        return idx[: self.steps_per_epoch * self.local_batch]

    def _loader(self, indices: list[int], dataset: Dataset, batch_size: int) -> DataLoader:
        return DataLoader(dataset, batch_size=batch_size, sampler=_ListSampler(indices),
                          num_workers=self.cfg.num_workers, drop_last=False, collate_fn=collate,
                          pin_memory=self.device.type == "cuda")

    def batches(self) -> Iterator[dict[str, Any]]:
        """Batches from the current step on, epoch after epoch (resumes mid-epoch exactly)."""
        while self.step < self.total_steps:
            epoch, offset = divmod(self.step, self.steps_per_epoch)
            if hasattr(self.train_set, "set_epoch"):
                self.train_set.set_epoch(epoch)
            idx = self.epoch_indices(epoch)[offset * self.local_batch:]
            for batch in self._loader(idx, self.train_set, self.local_batch):
                yield batch
                if self.step >= self.total_steps:
                    return

    def _prepare(self, batch: dict[str, Any]) -> dict[str, Any]:
        batch = to_device(batch, self.device, non_blocking=True)
        if self.online is not None and "keypoints0" not in batch:
            batch = self.online(batch)
        return batch

    # ---- one step ------------------------------------------------------------------------------
    def train_step(self, batch: dict[str, Any]) -> dict[str, float]:
        """One optimiser step on ``batch``; returns the batch-mean losses (before the step) and lr."""
        cfg = self.cfg
        self.model.train()
        batch = self._prepare(batch)
        if cfg.max_keypoints_range and not self.start_layer and not cfg.line_path_layers:
            # one keypoint budget per batch, a function of (seed, step); trunk states carry their pair's budget
            batch = apply_keypoint_budget(batch, batch_budget(cfg.seed, self.step, *cfg.max_keypoints_range))
        group = self.optimizer.param_groups[0]
        lr = group["lr"] / group.get("lr_factor", 1.0)  # the base lr (checkpoints before lr_scaling: one group)
        self.optimizer.zero_grad(set_to_none=True)
        with torch.autocast(device_type=self.device.type, dtype=self.amp_dtype, enabled=self.use_amp):
            pred = self._forward(batch)
            teacher_pred = self.teacher(batch) if self.teacher is not None else None
        pred = {k: ([t.float() for t in v] if k in _ALL_KEYS else v) for k, v in pred.items()}
        # the line path trains no confidence head: no confidence term
        losses = matcher_loss(pred, batch, balance=cfg.nll_balancing, with_confidence=not cfg.line_path_layers)
        if teacher_pred is not None:
            losses = add_distillation(losses, pred, teacher_pred, batch, cfg.distill_weight)
        loss = losses["total"].mean()
        if self.scaler.is_enabled():
            self.scaler.scale(loss).backward()
            self.scaler.unscale_(self.optimizer)
        else:
            loss.backward()
        max_norm = cfg.clip_grad if cfg.clip_grad else float("inf")
        gnorm = torch.nn.utils.clip_grad_norm_([q for q in self.model.parameters() if q.requires_grad], max_norm)
        finite = bool(torch.isfinite(gnorm))  # grads are all-reduced: every rank agrees
        if self.scaler.is_enabled():
            self.scaler.step(self.optimizer)  # skips non-finite steps itself
            self.scaler.update()
        elif finite:
            self.optimizer.step()
        else:
            self.optimizer.zero_grad(set_to_none=True)
        self.scheduler.step()
        self.step += 1
        out = {k: float(v.detach().mean()) for k, v in losses.items()}
        out.update({"lr": lr, "grad_norm": float(gnorm), "skipped": float(not finite)})
        return out

    def _forward(self, batch: dict[str, Any]) -> dict[str, Any]:
        """The training forward: every layer, or with ``line_path_layers`` the last ones from the batch's
        trunk states (``trunk_states0/1``)."""
        if self.cfg.line_path_layers:
            return self.net(batch, return_all_layers=True, start_layer=self.start_layer,
                            states=(batch["trunk_states0"], batch["trunk_states1"]))
        return self.net(batch, return_all_layers=True)

    @torch.no_grad()
    def batch_loss(self, batch: dict[str, Any]) -> float:
        """Training loss (all layers + confidence) of ``batch`` in training mode, without a step."""
        self.model.train()
        batch = self._prepare(batch)
        pred = self._forward(batch)
        return float(matcher_loss(pred, batch, balance=self.cfg.nll_balancing,
                                  with_confidence=not self.cfg.line_path_layers)["total"].mean())

    # ---- validation ------------------------------------------------------------------------------
    @torch.no_grad()
    def validate(self, dataset: Dataset | None = None, max_batches: int | None = None) -> dict[str, float]:
        """Point and line AP / precision / recall (§3.2, pooled over pairs) and the validation loss
        (final layer, no confidence term) on the validation set, in eval mode."""
        from ..eval.metrics import APAccumulator

        ds = self.val_set if dataset is None else dataset
        if ds is None:
            return {}
        was_training = self.model.training
        self.model.eval()
        pt, ln = APAccumulator(), APAccumulator()
        losses: list[torch.Tensor] = []
        loader = self._loader(list(range(len(ds))), ds, self.local_batch)
        for bi, batch in enumerate(loader):
            if max_batches is not None and bi >= max_batches:
                break
            batch = self._prepare(batch)
            with torch.autocast(device_type=self.device.type, dtype=self.amp_dtype, enabled=self.use_amp):
                pred = self.model(batch)
            losses.append(matcher_val_loss({k: (v.float() if isinstance(v, torch.Tensor) else v)
                                            for k, v in pred.items()}, batch, self.cfg.nll_balancing).cpu())
            # padded slots carry GT -2 and are dropped by the accumulator
            pt.add(pred["matches0"].cpu(), pred["matching_scores0"].float().cpu(), batch["gt_matches0"].cpu())
            ln.add(pred["line_matches0"].cpu(), pred["line_matching_scores0"].float().cpu(),
                   batch["gt_line_matches0"].cpu())
        self.model.train(was_training)
        pts, lns = pt.compute(), ln.compute()  # percent
        return {"val_loss": float(torch.cat(losses).mean()) if losses else float("nan"),
                "point_ap": float(pts["ap"]), "point_precision": float(pts["precision"]),
                "point_recall": float(pts["recall"]), "line_ap": float(lns["ap"]),
                "line_precision": float(lns["precision"]), "line_recall": float(lns["recall"])}

    # ---- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "format": TRAIN_FORMAT, "version": 1,
            "config": self.cfg.to_dict(),
            "model_config": self.model.conf.to_dict(),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "step": self.step,
            "best": dict(self.best),
            "rng": rng_state(),
        }

    def save(self, path: os.PathLike) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.state_dict(), str(tmp))
        replace_durably(tmp, path)
        return path

    def load(self, path: os.PathLike) -> None:
        """Restore a training checkpoint (model, optimiser, scheduler, scaler, step, best, RNG)."""
        st = read_train_checkpoint(path)
        self.model.load_state_dict(st["model"], strict=True)
        try:
            self.optimizer.load_state_dict(st["optimizer"])
        except ValueError as exc:  # another parameter grouping (lr_scaling) than the checkpoint's
            raise ValueError(f"'{path}': the optimiser state does not fit this run's parameter groups "
                             f"(was lr_scaling changed?): {exc}") from None
        self.scheduler.load_state_dict(st["scheduler"])
        self.scheduler.lr_lambdas = [self.lr_rule] * len(self.optimizer.param_groups)  # the rule of this run's config (same by default)
        self.scaler.load_state_dict(st["scaler"])
        self.step = int(st["step"])
        self.best = dict(st["best"])
        set_rng_state(st["rng"])

    def save_weights(self, path: os.PathLike, meta: dict[str, Any] | None = None) -> Path:
        """The model alone, in the package's checkpoint format (fp16), for shipping / ``Pipeline(weights=...)``."""
        from lightgluestick.matching.checkpoints import save_checkpoint

        return save_checkpoint(self.model, path, meta=meta, half=True)

    # ---- logging ---------------------------------------------------------------------------------
    def _log_csv(self, name: str, row: dict[str, Any]) -> None:
        path = self.out / name
        if name not in self._csv_ready and path.exists():
            self._trim_csv(path)
        new = name not in self._csv_ready and not path.exists()
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        self._csv_ready.add(name)

    def _trim_csv(self, path: Path) -> None:
        """Drop the rows of steps after the one this run started from: they belong to work lost with an
        interruption (steps past the last checkpoint, or a whole run that never saved one), which this
        run does again; without this a resumed run's log would hold two rows per redone step."""
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows or "step" not in rows[0]:
            return
        keep = [r for r in rows if r["step"] and int(float(r["step"])) <= self._start_step]
        if len(keep) == len(rows):
            return
        if not keep:
            path.unlink()
            return
        tmp = path.with_suffix(path.suffix + ".tmp")
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(keep)
        replace_durably(tmp, path)

    def _tb(self):
        if self._writer is None and self.cfg.tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except Exception:  # tensorboard not installed: CSV only
                import warnings

                warnings.warn("tensorboard is not installed: logging to CSV only "
                              "(pip install 'lightgluestick[train]', or set tensorboard: false)", stacklevel=2)
                self._writer = False
            else:
                self._writer = SummaryWriter(str(self.out / "tb"))
        return self._writer or None

    def _log(self, prefix: str, values: dict[str, float]) -> None:
        w = self._tb()
        if w is not None:
            for k, v in values.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    w.add_scalar(f"{prefix}/{k}", v, self.step)

    # ---- the run ---------------------------------------------------------------------------------
    def fit(self) -> dict[str, Any]:
        """Train to ``total_steps``, or until ``max_seconds`` have passed (validating and saving on the way);
        returns the last metrics, with ``stopped_by_time`` True when the budget ended the run early."""
        cfg = self.cfg
        main = self.dist.is_main
        if main:
            import yaml

            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
        bar = None
        if main and cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.total_steps, initial=self.step, desc="train", unit="step", dynamic_ncols=True)
        self._start_step = self.step  # 0, or the step of the checkpoint this run resumed from
        last_val: dict[str, float] = {}
        t_last = t_begin = time.perf_counter()
        acc: dict[str, list[float]] = {}
        out_of_time = False
        for batch in self.batches():
            t0 = time.perf_counter()
            info = self.train_step(batch)
            info["sec_per_step"] = time.perf_counter() - t0
            out_of_time = cfg.max_seconds is not None and time.perf_counter() - t_begin >= cfg.max_seconds
            if self.dist.enabled:  # every rank stops at the same step
                flag = torch.tensor([float(out_of_time)], device=self.device)
                torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
                out_of_time = bool(flag.item())
            last = self.step == self.total_steps or out_of_time
            for k, v in info.items():
                acc.setdefault(k, []).append(v)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{info['total']:.3f}", lr=f"{info['lr']:.2e}")
            if main and (self.step % cfg.log_every == 0 or last):
                row = {"step": self.step, "epoch": (self.step - 1) // self.steps_per_epoch}
                row.update({k: float(np.mean(v)) for k, v in acc.items()})
                row["skipped"] = float(np.sum(acc.get("skipped", [0.0])))
                row["wall_s"] = time.perf_counter() - t_last
                self._log_csv("train_log.csv", row)
                self._log("train", row)
                acc, t_last = {}, time.perf_counter()
            do_val = self.val_set is not None and (
                (cfg.val_every and self.step % cfg.val_every == 0) or last)
            if do_val:
                if main:
                    last_val = self.validate()
                    self._log_csv("val_log.csv", {"step": self.step, **last_val})
                    self._log("val", last_val)
                    if bar is not None:
                        bar.write(f"step {self.step}: " + ", ".join(f"{k} {v:.4f}" for k, v in last_val.items()))
                    if last_val["line_ap"] > self.best["line_ap"]:
                        self.best = {"line_ap": last_val["line_ap"], "step": self.step, **last_val}
                        self.save(self.out / "best.pt")
                        self.save_weights(self.out / "best_weights.pth",
                                          meta={"step": self.step, "val": last_val, "recipe": cfg.to_dict()})
                self.dist.barrier()
            if main and ((cfg.save_every and self.step % cfg.save_every == 0) or last):
                self.save(self.out / "last.pt")
            if last and self.step < self.total_steps:
                if bar is not None:
                    bar.write(f"max_seconds={cfg.max_seconds:g} reached at step {self.step}: stopped "
                              f"(last.pt written; --resume auto continues)")
                break
        if bar is not None:
            bar.close()
        if self._writer:
            self._writer.close()
        return {"step": self.step, "val": last_val, "best": self.best,
                "stopped_by_time": bool(out_of_time and self.step < self.total_steps)}
