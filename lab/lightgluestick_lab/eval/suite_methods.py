"""The suite's columns (layer 5): method names and options (``ours@W(depth=0.95)``), the matchers they
build on a pipeline, and the front-ends (merge radii) they need. Used by :mod:`.suite`."""

from __future__ import annotations

import copy
import inspect
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from .datasets import DATASETS
from .protocol import EvalUsageError, Method, check_names

SUITE_DATASETS = ("evd", "oxford_affine", "line_matching_benchmark", "synthetic_large_scale",
                  "synthetic_large_rotation")
SUITE_METHODS = ("ours", "lg-endpoints", "lightglue", "nn")
BASE_METHODS = ("ours", "lg-endpoints", "lightglue", "nn", "lbd")
#: datasets the suite can run (homography or line GT; scannet_sample has neither)
ALLOWED_DATASETS = tuple(sorted(set(DATASETS) - {"scannet_sample"}))
REFERENCE = "lightglue"
COLLAPSE_MIN_CORRECT = 20
COLLAPSE_RATIO = 0.5
DEFAULT_N_PAIRS = 20
#: inlier threshold (px) of the hybrid RANSAC whose corner-error AUC the suite reports (as ``eval homography``)
RANSAC_THRESHOLD = 2.0
MAX_GIVEN_LINES = 1000  # line_matching_benchmark: the longest benchmark segments kept (as eval homography)


# ----------------------------------------------------------------------------- counting (pure functions)

@dataclass(frozen=True)
class MethodSpec:
    """One column of the suite: ``label`` in the table, ``kind`` (a :data:`BASE_METHODS` name), and
    for ``ours`` the weights (None: the pipeline's default)."""

    label: str
    kind: str
    weights: str | None = None
    #: matcher options of an ``ours`` (or LightGlue baseline) column (``(("depth_confidence", 0.95), ...)``)
    options: tuple[tuple[str, float], ...] = ()

    @property
    def points(self) -> bool:
        return self.kind != "lbd"

    @property
    def lines(self) -> bool:
        return self.kind != "lightglue"


#: matcher options an ``ours(...)`` column may set (float values; -1 switches depth / width off)
METHOD_OPTIONS = ("depth_confidence", "width_confidence", "filter_threshold")
_OPTION_ALIASES = {"depth": "depth_confidence", "width": "width_confidence", "threshold": "filter_threshold"}
#: the LightGlue baselines' options (e.g. ``lightglue(depth=0.95;width=0.99)``: kornia LightGlue at its own
#: adaptive defaults); lg-endpoints cannot prune (its line pairing needs the full assignment)
_BASELINE_OPTIONS = {"lightglue": ("depth_confidence", "width_confidence"), "lg-endpoints": ("depth_confidence",)}


def _split_methods(text: str) -> list[str]:
    """Split at commas outside parentheses: ``"ours(depth=0.9;width=-1),nn"`` -> 2 names."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [m.strip() for m in out if m.strip()]


def _parse_options(m: str) -> tuple[str, tuple[tuple[str, float], ...]]:
    """``"ours@W(depth=0.95;width=0.99)"`` -> ``("ours@W", (("depth_confidence", 0.95), ...))``."""
    if "(" not in m:
        if ")" in m:
            raise EvalUsageError(f"method {m!r}: unbalanced parentheses")
        return m, ()
    if not m.endswith(")") or m.count("(") != 1 or m.count(")") != 1:
        raise EvalUsageError(f"method {m!r}: options go in one trailing '(key=value;...)'")
    base, body = m[:-1].split("(", 1)
    opts: dict[str, float] = {}
    for item in [x.strip() for x in body.split(";") if x.strip()]:
        if "=" not in item:
            raise EvalUsageError(f"method {m!r}: option {item!r} is not key=value")
        k, v = (x.strip() for x in item.split("=", 1))
        k = _OPTION_ALIASES.get(k, k)
        if k not in METHOD_OPTIONS:
            raise EvalUsageError(f"method {m!r}: unknown option {k!r}; choose among {', '.join(METHOD_OPTIONS)} "
                                 f"(or {', '.join(_OPTION_ALIASES)})")
        try:
            opts[k] = float(v)
        except ValueError:
            raise EvalUsageError(f"method {m!r}: option {k} must be a number, got {v!r}") from None
        if not (opts[k] == -1 or 0 < opts[k] <= 1):
            raise EvalUsageError(f"method {m!r}: option {k} must be -1 (off) or in (0, 1], got {v}")
    if not opts:
        raise EvalUsageError(f"method {m!r}: empty options")
    return base.strip(), tuple(sorted(opts.items()))


def parse_methods(methods: str | Sequence[str]) -> list[MethodSpec]:
    """``"ours,lg-endpoints,ours@PATH"`` -> :class:`MethodSpec` list; ``ours@X`` is labelled
    ``ours@<registry name>`` or ``ours@<file name>``. ``ours`` and ``ours@X`` take matcher options
    in a trailing ``(key=value;...)`` (keys :data:`METHOD_OPTIONS`, or ``depth`` / ``width`` /
    ``threshold``), e.g. ``ours(depth=0.95;width=0.99)``; the label keeps them as written.
    Unknown names, options, missing weights and duplicate labels raise
    :class:`~lightgluestick_lab.eval.protocol.EvalUsageError`."""
    from lightgluestick.weights import REGISTRY, resolve

    if isinstance(methods, str):
        methods = _split_methods(methods)
    if not methods:
        raise EvalUsageError("no methods given")
    specs: list[MethodSpec] = []
    for m in methods:
        if not isinstance(m, str):
            raise TypeError(f"method names must be strings, got {type(m).__name__}")
        m_full = m.strip()
        m, options = _parse_options(m_full)
        if options and m in _BASELINE_OPTIONS:
            bad = [k for k, _ in options if k not in _BASELINE_OPTIONS[m]]
            if bad:
                raise EvalUsageError(f"method {m_full!r}: {m} takes only {', '.join(_BASELINE_OPTIONS[m])}, "
                                     f"not {', '.join(bad)}")
            specs.append(MethodSpec(m_full.replace(" ", ""), m, None, options))
            continue
        if options and not (m == "ours" or m.startswith("ours@")):
            raise EvalUsageError(f"method {m_full!r}: only ours, ours@WEIGHTS, lightglue and lg-endpoints take options")
        if options:
            w = m[len("ours@"):] if m.startswith("ours@") else None
            if w is not None:
                try:
                    resolve(w)
                except FileNotFoundError as e:
                    raise EvalUsageError(f"method {m_full!r}: {e}") from None
            specs.append(MethodSpec(m_full.replace(" ", ""), "ours", w, options))
            continue
        if m.startswith("ours@"):
            w = m[len("ours@"):]
            if not w:
                raise EvalUsageError("'ours@' needs weights: ours@REGISTRY_NAME or ours@PATH")
            try:
                resolve(w)
            except FileNotFoundError as e:
                raise EvalUsageError(f"method {m!r}: {e}") from None
            label = f"ours@{w}" if w in REGISTRY else f"ours@{Path(w).name}"
            specs.append(MethodSpec(label, "ours", w))
        elif m in BASE_METHODS:
            specs.append(MethodSpec(m, m))
        else:
            raise EvalUsageError(f"unknown method {m!r}; choose among {', '.join(BASE_METHODS)} or ours@WEIGHTS")
    labels = [s.label for s in specs]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise EvalUsageError(f"duplicate methods: {', '.join(dup)}")
    return specs


def check_datasets(datasets: str | Sequence[str]) -> tuple[str, ...]:
    """Comma-separated or sequence of dataset names, each among :data:`ALLOWED_DATASETS`."""
    return check_names(datasets, ALLOWED_DATASETS, "dataset")


def check_positive(name: str, v: int | None) -> None:
    if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
        raise EvalUsageError(f"{name} must be a positive integer, got {v!r}")


def _file_info(weights: str | Path) -> dict[str, Any]:
    from lightgluestick.weights import REGISTRY, file_sha256, resolve

    path = resolve(weights)
    return {"name": str(weights) if str(weights) in REGISTRY else None, "file": path.name,
            "sha256": file_sha256(path)[:16]}


def build_suite_methods(specs: Sequence[MethodSpec], pipe, ours_weights: Any = None,
                        matcher_options: dict[str, Any] | None = None
                        ) -> tuple[dict[str, Method], dict[str, dict[str, Any]]]:
    """Callables of ``specs`` on ``pipe``'s device, and what each one runs (weights, thresholds).

    ``ours_weights``: what ``pipe`` was built with, for the record (None: the pipeline's default).
    ``matcher_options``: the matcher options the pipeline was given explicitly (``filter_threshold``,
    ``line_filter_threshold``); they apply to every ``ours@X`` too.

    ``ours@X`` is built as ``Pipeline(weights=X)`` builds its matcher, with the pipeline matcher's
    ``depth_confidence`` / ``width_confidence``: its filter thresholds are the checkpoint's own (the
    calibrated ones of ``train calibrate``), unless ``matcher_options`` or the column's
    ``threshold=`` option set them. The LightGlue baselines get the pipeline matcher's
    ``filter_threshold`` as their point and line threshold.
    """
    from lightgluestick_lab.baselines import NEEDS_IMAGES, build_baseline

    conf = pipe.matcher.conf
    th = float(conf.filter_threshold)
    fns: dict[str, Method] = {}
    info: dict[str, dict[str, Any]] = {}
    for s in specs:
        if s.kind == "ours":
            if s.weights is None and not s.options:
                model = pipe.matcher
                info[s.label] = {"kind": "ours", **pipe_weights(pipe, ours_weights)}
            elif s.weights is None:
                # the pipeline's own network, other options: a copy, so the pipeline's matcher is untouched
                model = copy.deepcopy(pipe.matcher)
                for k, v in s.options:
                    setattr(model.conf, k, float(v))
                model = model.to(pipe.device).eval()
                info[s.label] = {"kind": "ours", **pipe_weights(pipe, ours_weights)}
            else:
                from lightgluestick.matching import LightGlueStick

                # as Pipeline(weights=X) would: the session's depth / width, the checkpoint's thresholds
                # unless set explicitly
                explicit = {k: v for k, v in (matcher_options or {}).items()
                            if k in ("filter_threshold", "line_filter_threshold") and v is not None}
                kw = {"depth_confidence": conf.depth_confidence, "width_confidence": conf.width_confidence,
                      **explicit, **dict(s.options)}
                model = LightGlueStick(weights=s.weights, input_dim=pipe.frontend.descriptor_dim, **kw)
                model = model.to(pipe.device).eval()
                info[s.label] = {"kind": "ours", **_file_info(s.weights)}
            info[s.label]["filter_threshold"] = float(model.conf.filter_threshold)
            lth = model.conf.line_filter_threshold
            info[s.label]["line_filter_threshold"] = float(model.conf.filter_threshold if lth is None else lth)
            info[s.label]["depth_confidence"] = float(model.conf.depth_confidence)
            info[s.label]["width_confidence"] = float(model.conf.width_confidence)
            fns[s.label] = Method(s.label, model, False, pipe.device)
            continue
        kw: dict[str, Any] = {}
        if s.kind in ("lg-endpoints", "lightglue"):
            kw = {"filter_threshold": th} if s.kind == "lightglue" else {"filter_threshold": th, "line_threshold": th}
            kw.update(dict(s.options))
        b = build_baseline(s.kind, **kw)
        if isinstance(b, torch.nn.Module):
            b = b.to(pipe.device).eval()
        info[s.label] = {"kind": s.kind, **kw}
        if s.kind in ("lg-endpoints", "lightglue"):
            info[s.label].update(_file_info(inspect.signature(type(b)).parameters["weights"].default))
        fns[s.label] = Method(s.label, b, s.kind in NEEDS_IMAGES, pipe.device)
    return fns, info


def method_radii(specs: Sequence[MethodSpec], fns: dict[str, Method], pipe, radius_given: bool = False
                 ) -> dict[str, float]:
    """The junction merge radius each method's wireframes are built with, as a user would get them:
    ``ours@W`` at the radius W was trained with (``trained_frontend``, as ``Pipeline(weights=W)`` does),
    every other method at the pipeline's; with ``radius_given`` (the suite's pipeline was given a radius)
    every method at the pipeline's."""
    from lightgluestick.pipeline import trained_merge_radius

    out: dict[str, float] = {}
    for s in specs:
        trained = trained_merge_radius(fns[s.label].fn) if s.kind == "ours" and s.weights is not None else None
        out[s.label] = float(pipe.merge_radius) if radius_given or trained is None else trained
    return out


def frontend_variants(pipe, radii) -> dict[float, Any]:
    """``{radius: pipeline}``: ``pipe`` for its own radius (first), and for every other radius a pipeline
    with ``pipe``'s front-end settings but that merge radius (same matcher object; only its
    ``extract`` is used)."""
    import dataclasses

    from lightgluestick.frontend import Frontend
    from lightgluestick.pipeline import Pipeline

    out: dict[float, Any] = {float(pipe.merge_radius): pipe}
    for r in sorted({float(x) for x in radii} - set(out)):
        fe = Frontend(dataclasses.replace(pipe.frontend.config, merge_radius=r))
        out[r] = Pipeline(fe, pipe.matcher)
    return out


def pipe_weights(pipe, weights: Any = None) -> dict[str, Any]:
    """Registry name, file and hash of ``weights`` (None: the pipeline's default matcher weights)."""
    from lightgluestick.weights import matcher_weights

    if isinstance(weights, dict):
        return {"name": None, "file": "<checkpoint dict>", "sha256": None}
    return _file_info(matcher_weights(weights, pipe.features_name))


# ----------------------------------------------------------------------------- the run
