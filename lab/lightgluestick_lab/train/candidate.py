"""Candidate files (layer 6): the trained line path of a run, small enough to carry from one run to the next.

A candidate holds only the parameters a line-path run trains (:func:`~lightgluestick_lab.train.trunk.line_path_parameters`
of its last ``k`` layers) in float16, with the run's recipe, its step and, once judged, its gate figures
(``meta``). The frozen rest is the recipe's ``init``, so ``init + candidate`` is the whole matcher:
:func:`candidate_weights` writes it as a weights file for ``train calibrate``, the suite or
``Pipeline(weights=...)``; ``train fit ... init_from=FILE`` (``--init-from FILE``) starts a new run from it
with a fresh optimiser.

``lightgluestick train candidate --from RUN/last.pt --out FILE [--gate FILE.json]`` writes one from a training
checkpoint; ``lightgluestick train candidate --weights FILE --out W.pth`` turns one into a weights file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
from typing import Any

import torch

from lightgluestick.durable import replace_durably

__all__ = ["CANDIDATE_FORMAT", "save_candidate", "read_candidate", "load_candidate", "candidate_weights",
           "add_arguments", "run"]

CANDIDATE_FORMAT = "lightgluestick-line-path-candidate-v1"


def save_candidate(model: torch.nn.Module, k: int, path: str | os.PathLike,
                   meta: dict[str, Any] | None = None) -> Path:
    """Write the line path of the last ``k`` layers of ``model`` (float16) and ``meta`` (JSON-able) to ``path``
    (a temporary file, renamed). Returns ``path``."""
    from .trunk import line_path_parameters

    names = line_path_parameters(model, k)
    sd = model.state_dict()
    params = {n: sd[n].detach().to("cpu", torch.float16).clone() for n in names}
    for n, t in params.items():
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"parameter {n!r} is not finite in float16: not written")
    meta = dict(meta or {})
    json.dumps(meta)  # JSON-able, so it reads back with weights_only
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save({"format": CANDIDATE_FORMAT, "line_path_layers": int(k), "n_layers": int(model.conf.n_layers),
                "params": params, "meta": json.dumps(meta, sort_keys=True)}, str(tmp))
    replace_durably(tmp, path)
    return path


def read_candidate(path: str | os.PathLike) -> dict[str, Any]:
    """The record of a candidate file (``meta`` decoded); ValueError naming the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"candidate file not found: '{path}'")
    try:
        rec = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"cannot read candidate '{path}': {type(exc).__name__}") from None
    if not isinstance(rec, dict) or rec.get("format") != CANDIDATE_FORMAT:
        raise ValueError(f"'{path}' is not a line-path candidate file")
    params = rec.get("params")
    if not isinstance(params, dict) or not params or not all(isinstance(v, torch.Tensor) for v in params.values()):
        raise ValueError(f"candidate '{path}': no parameters")
    for n, t in params.items():
        if not t.is_floating_point() or not bool(torch.isfinite(t).all()):
            raise ValueError(f"candidate '{path}': parameter {n!r} is not a finite floating tensor")
    k = rec.get("line_path_layers")
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"candidate '{path}': line_path_layers must be a positive int, got {k!r}")
    try:
        rec = dict(rec, meta=json.loads(rec.get("meta") or "{}"))
    except ValueError:
        raise ValueError(f"candidate '{path}': meta is not JSON") from None
    return rec


def load_candidate(model: torch.nn.Module, path: str | os.PathLike) -> dict[str, Any]:
    """Copy a candidate's parameters into ``model`` (in place, cast to its dtype). Every name must be one of
    the model's line-path parameters with the same shape. Returns the candidate's ``meta``."""
    from .trunk import line_path_parameters

    rec = read_candidate(path)
    n_layers = int(model.conf.n_layers)
    if rec.get("n_layers") != n_layers or rec["line_path_layers"] > n_layers:
        raise ValueError(f"candidate '{path}' is for {rec.get('n_layers')} layers, the model has {n_layers}")
    allowed = set(line_path_parameters(model, n_layers))
    named = dict(model.named_parameters())
    for n, t in rec["params"].items():
        if n not in allowed:
            raise ValueError(f"candidate '{path}': {n!r} is not a line-path parameter of this model")
        if tuple(named[n].shape) != tuple(t.shape):
            raise ValueError(f"candidate '{path}': {n!r} has shape {tuple(t.shape)}, the model's is "
                             f"{tuple(named[n].shape)}")
    with torch.no_grad():
        for n, t in rec["params"].items():
            named[n].copy_(t.to(named[n].dtype))
    return rec["meta"]


def candidate_weights(path: str | os.PathLike, out: str | os.PathLike,
                      init: str | None = None) -> Path:
    """``init`` (default: the candidate's recipe's) with the candidate's parameters, as a weights file in the
    package's format (fp16; meta: the candidate's). Returns ``out``."""
    from lightgluestick.matching.checkpoints import save_checkpoint

    from .checkpoint import build_model
    from .config import load_config

    rec = read_candidate(path)
    recipe = dict(rec["meta"].get("recipe") or {})
    values = {k: v for k, v in recipe.items() if k in ("init", "filter_threshold", "input_dim", "n_layers")}
    if init is not None:
        values["init"] = init
    values.setdefault("train_cache", "unused")
    model = build_model(load_config(None, values))
    meta = load_candidate(model, path)
    return save_checkpoint(model, out, meta={"candidate": Path(path).name, **meta}, half=True)


# ------------------------------------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``lightgluestick train candidate (--from CKPT | --weights CAND) --out FILE [--gate JSON]``."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--from", dest="source", default=None,
                     help="a training checkpoint of a line-path run (last.pt / best.pt): write its candidate")
    src.add_argument("--weights", default=None, help="a candidate file: write it (with its init) as a weights file")
    p.add_argument("--out", required=True, help="the file to write")
    p.add_argument("--gate", default=None, help="a JSON file of gate figures to store in the candidate's meta")


def run(args: argparse.Namespace) -> int:
    """``lightgluestick train candidate``: one line on stdout; bad input raises ValueError."""
    out = Path(args.out)
    for src in (args.source, args.weights, args.gate):
        if src is not None and Path(src).resolve() == out.resolve():
            raise ValueError(f"--out '{out}' is one of the inputs")
    if out.exists() and out.is_dir():
        raise ValueError(f"--out '{out}' is a folder")
    gate = None
    if args.gate is not None:
        try:
            gate = json.loads(Path(args.gate).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"--gate '{args.gate}': {exc}") from None
    if args.weights is not None:
        if gate is not None:
            raise ValueError("--gate goes with --from (it is stored in the candidate)")
        candidate_weights(args.weights, out)
        print(f"weights of candidate '{args.weights}' in '{out}'")
        return 0
    from .checkpoint import model_from_train_checkpoint, read_train_checkpoint
    from .config import load_config

    st = read_train_checkpoint(args.source)
    cfg = load_config(None, dict(st["config"]))
    if not cfg.line_path_layers:
        raise ValueError(f"'{args.source}' is not a line-path run (line_path_layers is 0)")
    model = model_from_train_checkpoint(st)
    meta: dict[str, Any] = {"recipe": cfg.to_dict(), "step": int(st["step"])}
    if gate is not None:
        meta["gate"] = gate
    save_candidate(model, cfg.line_path_layers, out, meta)
    size = out.stat().st_size / 1e6
    if not math.isfinite(size):
        size = 0.0
    print(f"candidate of '{args.source}' (k = {cfg.line_path_layers}, step {st['step']}) in '{out}' ({size:.1f} MB)")
    return 0
