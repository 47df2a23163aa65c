"""``python -m lightgluestick_lab.bench gpu``: the matcher and the pipeline on a CUDA GPU, one table.

One prepared command for a GPU machine (it fits one call of a few minutes; ``--max-seconds`` stops
starting new measurements once the budget is spent and marks the rest as skipped). Median
milliseconds per image pair, timed with CUDA events around the call only (``torch.cuda.synchronize``
before the start event and after the end event; inputs are on the GPU beforehand), for

* **ours**: LightGlueStick (``bench matcher``'s model: our ALIKED weights, whose values do not change the
  cost; early exit and pruning off: all 9 layers) in
  ``fp32`` / ``fp16`` / ``bf16`` (:meth:`LightGlueStick.set_precision`), each **eager** and with
  :meth:`LightGlueStick.compile_layers` (``torch.compile`` of every transformer layer; GPU-oriented),
* **LightGlue**: ``kornia.feature.LightGlue`` (the ALIKED LightGlue weights, points only, same nodes,
  ``bench matcher``'s loader), eager, fp32 and under ``torch.autocast`` in fp16 / bf16,

at ``(keypoints, lines)`` sizes of ``bench matcher``'s synthetic wireframe pairs (default 1k, 2k, 4k keypoints
+ 250 lines), plus the **full pipeline** (ALIKED + OpenCV LSD + the matcher, ``Pipeline(device=...)``) on
the demo pair in each precision (stage times from :attr:`MatchResult.timings_ms`).

Without a CUDA device it refuses (exit code 2, one line). ``--device cpu --smoke`` runs the same code
on tiny inputs on the CPU (no compile unless ``--compile``): a check that it runs, not a measurement.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from collections.abc import Callable, Sequence

import torch

from .matcher import kornia_inputs, kornia_lightglue, ours, parse_sizes, synthetic_wireframe_pair

DEFAULT_SIZES = "1024:250,2048:250,4096:250"
SMOKE_SIZES = "64:12"
PRECISIONS = ("fp32", "fp16", "bf16")
_DT = {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}


def time_calls(fn: Callable[[], object], device: torch.device, repeats: int, warmup: int) -> float:
    """Median ms of ``fn()``: CUDA events (synchronised around the region) on a GPU, else ``perf_counter``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            torch.cuda.synchronize(device)
            start.record()
            fn()
            end.record()
            torch.cuda.synchronize(device)
            times.append(start.elapsed_time(end))
        else:
            t0 = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _to(data, device):
    out = {}
    for k, v in data.items():
        if isinstance(v, torch.Tensor):
            out[k] = v.to(device)
        elif isinstance(v, dict):
            out[k] = {kk: vv.to(device) for kk, vv in v.items()}
        else:
            out[k] = v
    return out


class Budget:
    """Wall-clock budget: ``ok()`` is False once ``seconds`` have passed since construction."""

    def __init__(self, seconds: float) -> None:
        self.t0, self.seconds = time.perf_counter(), seconds
        self.skipped = 0

    def ok(self) -> bool:
        if time.perf_counter() - self.t0 > self.seconds:
            self.skipped += 1
            return False
        return True


def run(device: torch.device, sizes, precisions: Sequence[str], repeats: int, warmup: int, compile_layers: bool,
        budget: Budget, pipeline: bool = True, smoke: bool = False) -> dict[str, list[dict]]:
    """Matcher rows (size x precision) and pipeline rows (precision); ``None`` entries were skipped."""
    base = ours("sparse").to(device)
    lightglue = kornia_lightglue().to(device)
    models: dict[str, torch.nn.Module] = {}
    for p in precisions:
        models[f"{p}/eager"] = copy.deepcopy(base).set_precision(p)
        if compile_layers:
            models[f"{p}/compiled"] = copy.deepcopy(base).set_precision(p).compile_layers()
    rows: list[dict] = []
    for k, n_lines in sizes:
        data = _to(synthetic_wireframe_pair(k, n_lines, seed=k + n_lines), device)
        kdata = kornia_inputs(data)
        for p in precisions:
            row = {"keypoints": k, "lines": n_lines, "nodes": data["keypoints0"].shape[1], "precision": p}
            for kind in ("eager", "compiled"):
                m = models.get(f"{p}/{kind}")
                if m is None or not budget.ok():
                    row[kind] = None
                    continue

                def call(m=m, data=data):
                    with torch.inference_mode():
                        return m(data)

                row[kind] = time_calls(call, device, repeats, warmup + (2 if kind == "compiled" else 0))
            if budget.ok():
                def lg(p=p, kdata=kdata):
                    with torch.inference_mode(), torch.autocast(device.type, dtype=_DT[p], enabled=p != "fp32"):
                        return lightglue(kdata)

                row["lightglue"] = time_calls(lg, device, repeats, warmup)
            else:
                row["lightglue"] = None
            rows.append(row)
    prow: list[dict] = []
    if pipeline:
        from lightgluestick.paths import DEMO_PAIR
        from lightgluestick.pipeline import Pipeline

        for p in precisions[:1] if smoke else precisions:
            if not budget.ok():
                prow.append({"precision": p, "timings": None})
                continue
            small = dict(resize=320, max_keypoints=256, max_lines=50) if smoke else {}
            pipe = Pipeline(device=str(device), precision=p, **small)
            pipe.match(*map(str, DEMO_PAIR))  # warm-up
            stats: dict[str, list[float]] = {}
            for _ in range(repeats):
                r = pipe.match(*map(str, DEMO_PAIR))
                for key, v in r.timings_ms.items():
                    stats.setdefault(key, []).append(v)
            prow.append({"precision": p, "timings": {key: statistics.median(v) for key, v in stats.items()},
                         "matches": (len(r.point_matches), len(r.line_matches)), "nodes": len(r.keypoints0)})
    return {"matcher": rows, "pipeline": prow}


def _ms(v: float | None) -> str:
    return "skipped" if v is None else f"{v:.2f}"


def _ratio(a: float | None, b: float | None) -> str:
    return "-" if a is None or b is None or b == 0 else f"{a / b:.2f}"


def format_table(res: dict[str, list[dict]], device: torch.device, repeats: int, seconds: float, skipped: int) -> str:
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    lines = [f"{name}, torch {torch.__version__}, median of {repeats} per cell (CUDA events), ms per pair; "
             f"early exit and pruning off (9 layers); {seconds:.0f} s"
             + (f", {skipped} measurement(s) skipped by --max-seconds" if skipped else ""), "",
             "| kp + lines | nodes | precision | ours eager | ours compiled | LightGlue | ours / LightGlue | "
             "compiled / eager | compiled / LightGlue |",
             "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in res["matcher"]:
        lines.append(f"| {r['keypoints']} + {r['lines']} | {r['nodes']} | {r['precision']} | {_ms(r['eager'])} | "
                     f"{_ms(r.get('compiled'))} | {_ms(r['lightglue'])} | {_ratio(r['eager'], r['lightglue'])} | "
                     f"{_ratio(r.get('compiled'), r['eager'])} | {_ratio(r.get('compiled'), r['lightglue'])} |")
    if res["pipeline"]:
        keys = ["load", "lines", "wireframe", "features", "matcher", "total"]
        lines += ["", "Full pipeline on the demo pair (both images; ms, median):", "",
                  "| precision | " + " | ".join(keys) + " | nodes | point / line matches |",
                  "| --- |" + " ---: |" * (len(keys) + 1) + " --- |"]
        for r in res["pipeline"]:
            if r["timings"] is None:
                lines.append(f"| {r['precision']} | " + " | ".join("skipped" for _ in keys) + " | - | - |")
                continue
            t = r["timings"]
            lines.append(f"| {r['precision']} | " + " | ".join(f"{t.get(k, 0.0):.1f}" for k in keys)
                         + f" | {r['nodes']} | {r['matches'][0]} / {r['matches'][1]} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    from lightgluestick.options import add_device

    p = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench gpu", description=__doc__.split("\n")[0])
    add_device(p, "cuda", more="; the CPU only with --smoke")
    p.add_argument("--sizes", default=None, help=f"KEYPOINTS:LINES,... (default {DEFAULT_SIZES}; smoke {SMOKE_SIZES})")
    p.add_argument("--precisions", default=",".join(PRECISIONS), help="comma-separated (default %(default)s)")
    p.add_argument("--repeats", type=int, default=None, help="timed calls per cell (default 20; smoke 1)")
    p.add_argument("--warmup", type=int, default=None, help="untimed calls first (default 5; smoke 0)")
    p.add_argument("--max-seconds", type=float, default=420.0,
                   help="no new measurement starts after this many seconds (default %(default)s: fits one "
                        "10-minute call with the start-up)")
    p.add_argument("--no-compile", action="store_true", help="skip the compile_layers() column")
    p.add_argument("--compile", action="store_true", help="with --smoke: compile too (slow on a CPU)")
    p.add_argument("--no-pipeline", action="store_true", help="skip the full pipeline on the demo pair")
    p.add_argument("--smoke", action="store_true",
                   help="tiny sizes, one repeat, the pipeline at 320 px (256 keypoints, 50 lines) in the first precision: proves the code runs (tests)")
    args = p.parse_args(list(argv) if argv is not None else None)
    try:
        device = torch.device(args.device)
    except RuntimeError:
        p.error(f"--device: not a device: {args.device!r}")
    if device.type != "cuda" and not args.smoke:
        print(f"bench gpu: --device {args.device} is not a CUDA device; the CPU runs only with --smoke", file=sys.stderr)
        return 2
    if device.type == "cuda" and not torch.cuda.is_available():
        print("bench gpu: no CUDA device here (torch.cuda.is_available() is False); run it on a GPU machine, "
              "or use --device cpu --smoke to check that the code runs", file=sys.stderr)
        return 2
    precisions = [x.strip() for x in args.precisions.split(",") if x.strip()]
    if not precisions or any(x not in PRECISIONS for x in precisions):
        p.error(f"--precisions: each must be one of {PRECISIONS}, got {args.precisions!r}")
    try:
        sizes = parse_sizes(args.sizes or (SMOKE_SIZES if args.smoke else DEFAULT_SIZES))
    except ValueError as exc:
        p.error(str(exc))
    repeats = args.repeats if args.repeats is not None else (1 if args.smoke else 20)
    warmup = args.warmup if args.warmup is not None else (0 if args.smoke else 5)
    if repeats < 1 or warmup < 0 or args.max_seconds <= 0:
        p.error("--repeats must be >= 1, --warmup >= 0, --max-seconds > 0")
    compile_layers = not args.no_compile and (args.compile or not args.smoke)
    budget = Budget(args.max_seconds)
    if device.type == "cpu":
        torch.set_num_threads(min(2, torch.get_num_threads()))
    res = run(device, sizes, precisions, repeats, warmup, compile_layers, budget, pipeline=not args.no_pipeline,
              smoke=args.smoke)
    print(format_table(res, device, repeats, time.perf_counter() - budget.t0, budget.skipped))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
