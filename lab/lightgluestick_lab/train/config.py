"""Training configuration: one dataclass, defaults in one place, recipes in YAML.

A recipe (``lightgluestick/train/recipes/{cpu,gpu}.yaml``, or any YAML file) sets a subset of the
fields of :class:`TrainConfig`; command-line overrides ``key=value`` (YAML-parsed values) come last.
Unknown keys are errors, never silently ignored. A recipe may start with ``base: cpu`` (a shipped name or
a .yaml path): that recipe's keys are loaded first and this recipe's keys override them.

Learning-rate rule (docs/reference.md §1.2): ``lr(u) = lr * gamma ** max(0, u - start + 1)`` with
``gamma = 10 ** (-1 / exp_div_10)`` and ``u`` the epoch (``lr_unit: epoch``, the reference) or the step.
Left empty, ``start`` = half of the run and ``exp_div_10`` = a quarter of it, i.e. the reference's
"40 epochs, decay from 20, /10 every 10" scaled to the recipe: the lr ends 100x lower.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

__all__ = ["TrainConfig", "load_config", "recipe_path", "parse_lr_scaling", "LIGHTGLUE_LAYERS", "RECIPES_DIR",
           "HOMOGRAPHY_KINDS"]

RECIPES_DIR = Path(__file__).resolve().parent / "recipes"
#: the recipe of ``train export`` / ``train fit`` when none is given
DEFAULT_RECIPE = "cpu"

#: the kinds of :attr:`TrainConfig.homography_mix`
HOMOGRAPHY_KINDS = ("perspective", "zoom", "rotation")


@dataclass
class TrainConfig:
    # ---- data -------------------------------------------------------------------------------
    #: HDF5 feature caches written by ``lightgluestick train export`` (the CPU path).
    train_cache: str | None = None
    val_cache: str | None = None
    #: image sources (folder / .txt list) for online extraction (``online: true``, the GPU path).
    train_images: str | None = None
    val_images: str | None = None
    online: bool = False
    n_train_pairs: int | None = None  # online: default one pair per image
    n_val_pairs: int | None = None
    data_seed: int = 0  # pair list seed (val pairs use data_seed + 1)
    patch_shape: list[int] = field(default_factory=lambda: [640, 480])
    augment: bool = True
    resample_each_epoch: bool = False
    # front-end (online, and what the cache must have been made with)
    features: str = "aliked"
    lines: str = "opencv"
    max_keypoints: int = 512  # §1.3 homography stage; the front-end's (and the cache's) keypoint budget
    #: inference conditions: ``[lo, hi]`` draws one keypoint budget per training batch,
    #: uniform in ``lo..hi`` (seeded by ``seed`` and the step, so a resumed run draws the same); each pair
    #: keeps its junctions and its ``budget`` highest-scoring keypoints. ``hi <= max_keypoints`` (the cache
    #: must hold the largest budget). Empty: every batch uses all cached keypoints.
    max_keypoints_range: list[int] | None = None
    #: homography sampler mixture (:func:`lightgluestick_lab.train.data.sample_training_homographies`):
    #: weights of ``perspective`` (§1.1, the reference's), ``zoom`` (a region ``s`` times smaller,
    #: ``s`` log-uniform in ``zoom_range``) and ``rotation`` (in-plane, uniform in +-``max_rotation`` deg).
    homography_mix: dict[str, float] = field(default_factory=lambda: {"perspective": 1.0})
    zoom_range: list[float] = field(default_factory=lambda: [2.0, 8.0])
    max_rotation: float = 180.0
    max_lines: int = 250
    merge_radius: float = 4.0  # wireframe endpoint merge / keypoint removal radius (§1.3: 4 in training)
    num_workers: int = 0

    # ---- model --------------------------------------------------------------------------------
    #: a registry name (default: the converted LightGlue-ALIKED = "LightGlue on endpoints"), a
    #: checkpoint in our format, or a training checkpoint of this loop (model weights only).
    init: str = "aliked-lightglue"
    n_layers: int | None = None  # only for a fresh model (init: none), e.g. tiny tests
    input_dim: int = 128  # descriptor size of the features (ALIKED: 128)
    checkpointed: bool = False  # gradient checkpointing of every transformer layer
    filter_threshold: float = 0.1  # match threshold at validation

    # ---- optimisation ---------------------------------------------------------------------------
    batch_size: int = 4  # global; divided by the number of processes under torchrun
    epochs: int = 10
    max_steps: int | None = None  # stop early (counts optimiser steps)
    #: wall-clock budget of this process's training loop in seconds: after the step that reaches it, the
    #: last checkpoint is written and the run stops (``--resume auto`` goes on later); empty = no budget.
    #: The lr schedule still counts steps: pick ``max_steps`` and the decay for the steps the budget buys.
    max_seconds: float | None = None
    lr: float = 1e-4
    lr_schedule: str = "exp"  # "exp" (§1.2) or "constant"
    lr_unit: str = "epoch"  # "epoch" or "step"
    lr_decay_start: float | None = None
    lr_exp_div_10: float | None = None
    #: per-parameter lr factors, ``[[factor, [regex, ...]], ...]``: a parameter whose name matches one of
    #: the regexes (``re.search``) of the first such rule trains at ``lr * factor``; ``factor: 0`` freezes
    #: it (no gradient, not in the optimiser). As glue-factory's ``train.lr_scaling``. Names are those of
    #: the model's ``state_dict`` (``transformers.3.self_attn.Wqkv.weight``, ``log_assignment.0.final_proj_line.bias``);
    #: ``"@lightglue"`` stands for :data:`LIGHTGLUE_LAYERS`, e.g. ``[[0.1, ["@lightglue"]]]``.
    lr_scaling: list[Any] = field(default_factory=list)
    clip_grad: float | None = None  # max gradient norm; the reference uses none
    amp: bool = False  # mixed precision (CUDA only)
    amp_dtype: str = "float16"  # "float16" (with GradScaler) or "bfloat16"
    nll_balancing: float = 0.5
    #: weight of the distillation term (:func:`lightgluestick_lab.train.loss.distillation_loss`):
    #: KL(teacher || student) of the keypoint rows' (and columns') assignment distributions, the teacher
    #: being ``init`` run without lines and without gradient on the same batch. 0 = off (no teacher built).
    distill_weight: float = 0.0

    # ---- cached trunk (:mod:`lightgluestick_lab.train.trunk`) ------------------------------------------
    #: train only the line path (ALMP + line heads) of the last ``k`` layers from cached trunk states, every
    #: other parameter frozen and deep supervision on those ``k`` layers; 0 = off (train from the cache).
    line_path_layers: int = 0
    #: the folder of trunk states written by ``train export-trunk`` (read when ``line_path_layers > 0``)
    trunk_cache: str | None = None
    #: the ``k`` whose entering states ``train export-trunk`` stores
    trunk_splits: list[int] = field(default_factory=lambda: [1, 3, 9])
    trunk_dtype: str = "float32"  # "float32" or "float16" states
    #: the first this many pairs of the training cache get trunk states (the export costs one forward of the
    #: trunk per pair); empty = every pair
    trunk_pairs: int | None = None
    #: a candidate file (``train candidate``) whose parameters replace the initial model's at the start of a
    #: new run (a fresh optimiser), e.g. ``candidates/line_path.pth``; empty = none
    init_from: str | None = None
    #: linear lr warm-up over this many steps (a run continued from ``init_from`` with a fresh optimiser)
    lr_warmup: int = 0

    # ---- loop ---------------------------------------------------------------------------------
    output_dir: str = "runs/train"
    seed: int = 0
    device: str = "auto"  # "auto", "cpu", "cuda", "cuda:1", ...
    num_threads: int | None = None  # torch CPU threads
    log_every: int = 10
    val_every: int = 200  # steps; 0 = only at the end
    save_every: int = 200  # steps; the last checkpoint is also written at the end
    tensorboard: bool = True  # used when the tensorboard package is installed
    progress: bool = True  # tqdm bar
    #: DDP: the set of used parameters can change between batches (e.g. a batch without lines skips
    #: ALMP work, the last confidence head is never supervised), so unused parameters are searched for
    ddp_find_unused_parameters: bool = True

    def validate(self) -> TrainConfig:
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(msg)

        pos_int = ("max_keypoints", "max_lines", "batch_size", "epochs", "log_every", "input_dim")
        for k in pos_int:
            v = getattr(self, k)
            need(isinstance(v, int) and not isinstance(v, bool) and v > 0, f"{k} must be a positive integer, got {v!r}")
        for k in ("val_every", "save_every", "num_workers", "seed", "data_seed", "line_path_layers", "lr_warmup"):
            v = getattr(self, k)
            need(isinstance(v, int) and not isinstance(v, bool) and v >= 0, f"{k} must be a non-negative integer, got {v!r}")
        for k in ("max_steps", "n_train_pairs", "n_val_pairs", "n_layers", "num_threads", "trunk_pairs"):
            v = getattr(self, k)
            need(v is None or (isinstance(v, int) and not isinstance(v, bool) and v > 0),
                 f"{k} must be empty or a positive integer, got {v!r}")
        need(self.max_seconds is None or (isinstance(self.max_seconds, (int, float)) and not isinstance(self.max_seconds, bool)
                                          and math.isfinite(self.max_seconds) and self.max_seconds > 0),
             f"max_seconds must be empty or a positive number of seconds, got {self.max_seconds!r}")
        need(isinstance(self.lr, (int, float)) and self.lr > 0, f"lr must be positive, got {self.lr!r}")
        need(self.lr_schedule in ("exp", "constant"), f"lr_schedule must be 'exp' or 'constant', got {self.lr_schedule!r}")
        need(self.lr_unit in ("epoch", "step"), f"lr_unit must be 'epoch' or 'step', got {self.lr_unit!r}")
        need(self.lr_exp_div_10 is None or self.lr_exp_div_10 > 0, "lr_exp_div_10 must be positive")
        need(self.clip_grad is None or self.clip_grad > 0, "clip_grad must be empty or positive")
        self.lr_scaling = parse_lr_scaling(self.lr_scaling)
        need(self.amp_dtype in ("float16", "bfloat16"), f"amp_dtype must be float16 or bfloat16, got {self.amp_dtype!r}")
        need(0.0 <= self.nll_balancing <= 1.0, "nll_balancing must be in [0, 1]")
        need(isinstance(self.distill_weight, (int, float)) and not isinstance(self.distill_weight, bool)
             and math.isfinite(self.distill_weight) and self.distill_weight >= 0,
             f"distill_weight must be a finite number >= 0, got {self.distill_weight!r}")
        if self.max_keypoints_range is not None:
            r = self.max_keypoints_range
            need(isinstance(r, (list, tuple)) and len(r) == 2
                 and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in r) and r[0] <= r[1],
                 f"max_keypoints_range must be [lo, hi] with positive integers lo <= hi, got {r!r}")
            need(r[1] <= self.max_keypoints,
                 f"max_keypoints_range {list(r)} reaches beyond max_keypoints={self.max_keypoints}: the front-end "
                 f"(and the cache) must keep the largest budget, set max_keypoints: {r[1]}")
            self.max_keypoints_range = [int(r[0]), int(r[1])]
        mix = self.homography_mix
        need(isinstance(mix, dict) and mix and set(mix) <= set(HOMOGRAPHY_KINDS)
             and all(isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 for v in mix.values())
             and sum(mix.values()) > 0,
             f"homography_mix must map some of {list(HOMOGRAPHY_KINDS)} to weights >= 0 (not all 0), got {mix!r}")
        zr = self.zoom_range
        need(isinstance(zr, (list, tuple)) and len(zr) == 2
             and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in zr) and 1.0 <= zr[0] <= zr[1],
             f"zoom_range must be [min, max] with 1 <= min <= max, got {zr!r}")
        need(isinstance(self.max_rotation, (int, float)) and 0.0 <= self.max_rotation <= 180.0,
             f"max_rotation must be in [0, 180] degrees, got {self.max_rotation!r}")
        need(isinstance(self.patch_shape, (list, tuple)) and len(self.patch_shape) == 2
             and all(isinstance(v, int) and v >= 16 for v in self.patch_shape),
             f"patch_shape must be [W, H] with integers >= 16, got {self.patch_shape!r}")
        ts = self.trunk_splits
        need(isinstance(ts, (list, tuple)) and ts and all(isinstance(v, int) and not isinstance(v, bool) and v > 0
                                                         for v in ts),
             f"trunk_splits must be a non-empty list of positive layer counts, got {ts!r}")
        need(self.trunk_dtype in ("float32", "float16"), f"trunk_dtype must be float32 or float16, got {self.trunk_dtype!r}")
        if self.line_path_layers:
            need(self.trunk_cache is not None, "line_path_layers > 0 trains from cached trunk states: set trunk_cache "
                                               "(a folder from 'train export-trunk')")
            need(not self.online, "line_path_layers > 0 trains from cached trunk states, not online")
            need(self.distill_weight == 0, "line_path_layers > 0 freezes the point path: distill_weight must be 0")
        if self.online:
            need(self.train_images is not None, "online training needs train_images (a folder or a .txt list)")
        else:
            need(self.train_cache is not None, "training from a cache needs train_cache (an .h5 from 'train export'); "
                                               "or set online: true with train_images")
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    # ---- learning rate ---------------------------------------------------------------------------
    def lr_params(self, steps_per_epoch: int, total_steps: int) -> dict[str, float]:
        """``start`` and ``exp_div_10`` in units of ``lr_unit``, filled from the run length when empty."""
        total_units = (total_steps / max(steps_per_epoch, 1)) if self.lr_unit == "epoch" else total_steps
        total_units = max(1.0, float(math.ceil(total_units)))
        half = max(1.0, float(math.floor(total_units / 2.0))) if self.lr_unit == "epoch" else total_units / 2.0
        start = self.lr_decay_start if self.lr_decay_start is not None else half
        div = self.lr_exp_div_10 if self.lr_exp_div_10 is not None else max((total_units - start) / 2.0, 1e-9)
        return {"start": float(start), "exp_div_10": float(div),
                "steps_per_unit": float(steps_per_epoch if self.lr_unit == "epoch" else 1)}


#: regexes of the parameters a LightGlue checkpoint provides (attention, input projection, positional
#: encoding, point head); ``"@lightglue"`` in an ``lr_scaling`` rule stands for them. The rest (ALMP
#: ``line_layer``, ``final_proj_line``, ``endp_matchability``, ``token_confidence``) is LightGlueStick's own.
LIGHTGLUE_LAYERS = ("^input_proj", "^posenc", r"\.self_attn\.", r"\.cross_attn\.",
                    r"^log_assignment\.\d+\.(final_proj|matchability)\.")


def parse_lr_scaling(rules: Any) -> list[list[Any]]:
    """Check ``lr_scaling`` (``[[factor, [regex, ...]], ...]``; a single regex string is accepted) and
    return it normalised to ``[[float, [str, ...]], ...]``; a clear ``ValueError`` otherwise."""
    if rules is None:
        return []
    if not isinstance(rules, (list, tuple)):
        raise ValueError(f"lr_scaling must be a list of [factor, [regex, ...]] rules, got {rules!r}")
    out: list[list[Any]] = []
    for i, rule in enumerate(rules):
        if not (isinstance(rule, (list, tuple)) and len(rule) == 2):
            raise ValueError(f"lr_scaling[{i}] must be [factor, [regex, ...]], got {rule!r}")
        factor, pats = rule
        if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not math.isfinite(factor) or factor < 0:
            raise ValueError(f"lr_scaling[{i}]: the factor must be a finite number >= 0, got {factor!r}")
        if isinstance(pats, str):
            pats = [pats]
        if not (isinstance(pats, (list, tuple)) and pats and all(isinstance(q, str) and q for q in pats)):
            raise ValueError(f"lr_scaling[{i}]: the patterns must be a non-empty list of regex strings, got {pats!r}")
        expanded: list[str] = []
        for q in pats:
            if q == "@lightglue":
                expanded.extend(LIGHTGLUE_LAYERS)
                continue
            if q.startswith("@"):
                raise ValueError(f"lr_scaling[{i}]: unknown group {q!r} (known: '@lightglue')")
            try:
                re.compile(q)
            except re.error as exc:
                raise ValueError(f"lr_scaling[{i}]: {q!r} is not a valid regex ({exc})") from None
            expanded.append(q)
        out.append([float(factor), expanded])
    return out


def recipe_path(recipe: str | os.PathLike) -> Path:
    """A shipped recipe name (``"cpu"``, ``"gpu"``) or a YAML path."""
    p = Path(recipe)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ValueError(f"recipe file not found: '{p}'")
        return p
    q = RECIPES_DIR / f"{recipe}.yaml"
    if not q.is_file():
        names = sorted(x.stem for x in RECIPES_DIR.glob("*.yaml"))
        raise ValueError(f"unknown recipe {str(recipe)!r}; shipped recipes: {names} (or give a .yaml path)")
    return q


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader that also reads a number in exponent notation without a dot (``1e-3``) as a
    float, as YAML 1.2 does; YAML 1.1 (PyYAML) leaves it a string. Used for recipes and overrides alike."""


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$"),
                              list("-+0123456789"))


def _yaml(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)


def parse_overrides(overrides: Sequence[str]) -> dict[str, Any]:
    """``key=value`` strings as a dict, each value read as YAML (``1e-3`` as the number)."""
    out = {}
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not key=value")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = _yaml(v) if v.strip() else None
        except yaml.YAMLError as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ValueError(f"override {item!r}: the value is not valid YAML ({first})") from None
    return out


def config_help() -> str:
    """``key=default`` of every :class:`TrainConfig` field (the ``--help`` epilog of the train commands)."""
    import dataclasses

    items = []
    for f in fields(TrainConfig):
        if f.default is not dataclasses.MISSING:
            v = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            v = f.default_factory()  # type: ignore[misc]
        else:
            continue
        items.append(f"{f.name}={v!r}" if isinstance(v, str) else f"{f.name}={v}")
    return ("key=value overrides: every TrainConfig field; defaults before the recipe: " + ", ".join(items))


def _recipe_values(recipe: str | os.PathLike, seen: list[Path]) -> dict[str, Any]:
    """A recipe's keys; ``base: NAME|FILE`` first loads that recipe (a relative file is relative to this
    one), whose keys this recipe then overrides."""
    path = recipe_path(recipe)
    if path.resolve() in seen:
        raise ValueError(f"recipe '{path}': 'base' recipes form a cycle")
    try:
        loaded = _yaml(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"recipe '{path}' is not valid YAML: {exc}") from None
    if not isinstance(loaded, dict):
        raise ValueError(f"recipe '{path}' must be a mapping of config keys")
    base = loaded.pop("base", None)
    if base is None:
        return loaded
    if not isinstance(base, str) or not base:
        raise ValueError(f"recipe '{path}': base must be a recipe name or a .yaml path, got {base!r}")
    if Path(base).suffix in (".yaml", ".yml") and not Path(base).is_absolute():
        base = str(path.parent / base)
    values = _recipe_values(base, seen + [path.resolve()])
    values.update(loaded)
    return values


def load_config(recipe: str | os.PathLike | None = None,
                overrides: Sequence[str] | dict[str, Any] | None = None) -> TrainConfig:
    """Defaults, then the recipe, then the overrides (``["key=value", ...]`` or a dict); validated."""
    values: dict[str, Any] = {}
    if recipe is not None:
        values.update(_recipe_values(recipe, []))
    if overrides:
        values.update(overrides if isinstance(overrides, dict) else parse_overrides(overrides))
    known = {f.name for f in fields(TrainConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown config keys {unknown}; known: {sorted(known)}")
    return TrainConfig(**values).validate()
