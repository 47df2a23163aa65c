"""``python -m lightgluestick_lab.bench onnx``: the matcher in onnxruntime against PyTorch on CPU, in the same run.

Median milliseconds per image pair for

* **PyTorch**: LightGlueStick (default weights, fp32, default ALMP), early exit and pruning off, so it runs
  the same 9 layers as the ONNX graph,
* **onnxruntime**: its ONNX export (:func:`lightgluestick.matching.onnx.export_onnx`, fp32, exported once
  into a temporary folder at the start), CPU execution provider, graph optimisations on (the default),

at ``(keypoints, lines)`` sizes on the synthetic wireframe pairs of ``bench matcher``. Both use
``--threads`` threads (``torch.set_num_threads`` and onnxruntime's ``intra_op_num_threads``), are timed
interleaved after a warm-up (``bench matcher``'s helper), and the onnxruntime time includes its
input/output copies (numpy <-> torch). The table also gives the largest probability difference of
the two point log-assignments (``max |exp(a) - exp(b)|``) and whether the matches are the same.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from .matcher import CLOCKS, parse_sizes, synthetic_wireframe_pair, time_interleaved

DEFAULT_SIZES = "1024:150,2048:250"


def run(sizes: Sequence[tuple[int, int]], repeats: int, threads: int, warmup: int = 1, clock: str = "wall",
        weights: str | None = None) -> tuple[list[dict[str, float]], float]:
    """Rows of median ms per pair (PyTorch, onnxruntime) and the export time in seconds."""
    from lightgluestick.matching import LightGlueStick
    from lightgluestick.matching.onnx import OnnxMatcher, export_onnx
    from lightgluestick.weights import matcher_weights

    torch.set_num_threads(threads)
    weights = matcher_weights(weights, "aliked")
    model = LightGlueStick(weights=weights, input_dim=128, depth_confidence=-1, width_confidence=-1).eval()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "matcher.onnx"
        t0 = time.perf_counter()
        export_onnx(model, path, features="aliked", weights=weights)
        export_s = time.perf_counter() - t0
        om = OnnxMatcher(path, threads=threads)
        for k, n_lines in sizes:
            data = synthetic_wireframe_pair(k, n_lines, seed=k + n_lines)

            def torch_call(data=data):
                with torch.inference_mode():
                    return model(data)

            def onnx_call(data=data):
                return om(data)

            t = time_interleaved([torch_call, onnx_call], repeats, warmup, clock)
            med = [statistics.median(x) for x in t]
            a, b = torch_call(), om(data)
            same = all(torch.equal(a[key], b[key]) for key in ("matches0", "matches1", "line_matches0", "line_matches1"))
            rows.append({
                "keypoints": k, "lines": n_lines, "nodes0": data["keypoints0"].shape[1], "nodes1": data["keypoints1"].shape[1],
                "junctions": int(data["lines_junc_idx0"].max()) + 1, "torch": med[0], "onnxruntime": med[1],
                "ratio": med[1] / med[0], "prob_diff": float((a["log_assignment"].exp() - b["log_assignment"].exp()).abs().max()),
                "same": same,
            })
    return rows, export_s


def format_table(rows: Sequence[dict[str, float]], threads: int, repeats: int, clock: str, export_s: float) -> str:
    import onnxruntime

    what = "wall-clock" if clock == "wall" else "process CPU time"
    load = f"{os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else "n/a"
    lines = [
        f"CPU, {threads} thread(s) each, {what}, median of {repeats} interleaved runs, ms per pair "
        f"(torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}, load average {load}); export took {export_s:.1f} s",
        "",
        "| kp + lines | nodes (J) | PyTorch | onnxruntime | onnxruntime / PyTorch | max prob diff | same matches |",
        "| --- | --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in rows:
        lines.append(f"| {r['keypoints']} + {r['lines']} | {r['nodes0']}/{r['nodes1']} ({r['junctions']}) | "
                     f"{r['torch']:.1f} | {r['onnxruntime']:.1f} | {r['ratio']:.3f} | {r['prob_diff']:.1e} | "
                     f"{'yes' if r['same'] else 'no'} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    from lightgluestick.options import add_weights

    p = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench onnx", description=__doc__.split("\n")[0])
    p.add_argument("--threads", type=int, default=2, help="threads of both backends (default %(default)s)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--sizes", default=DEFAULT_SIZES, help="KEYPOINTS:LINES,... (default %(default)s)")
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall")
    add_weights(p)
    args = p.parse_args(list(argv) if argv is not None else None)
    if args.threads < 1 or args.repeats < 1 or args.warmup < 0:
        p.error("--threads and --repeats must be >= 1, --warmup >= 0")
    try:
        sizes = parse_sizes(args.sizes)
    except ValueError as exc:
        p.error(str(exc))
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        p.error('needs onnxruntime: pip install ".[onnx]"')
    rows, export_s = run(sizes, args.repeats, args.threads, args.warmup, args.clock, args.weights)
    print(format_table(rows, args.threads, args.repeats, args.clock, export_s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
