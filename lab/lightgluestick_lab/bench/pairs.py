"""``python -m lightgluestick_lab.bench pairs``: matcher throughput of ``match-pairs`` on CPU, batch size 1 vs B.

Pairs per second of :func:`lightgluestick.collection.match.match_items` (the code ``match-pairs`` runs on each
batch: ``pad_batch``, the matcher, ``split_batch``, the outputs to numpy) over a fixed set of synthetic pairs
shaped like real wireframes (:func:`lightgluestick_lab.bench.matcher.synthetic_wireframe_pair`: 1024 keypoints +
150 lines by default, a different seed and so a different number of junctions per pair, which makes the
batches padded), with the shipped ALIKED weights, early exit and pruning off. Each batch size B > 1 runs
three ways: as one tensor batch per B pairs (``--batch-nodes 0``), in calls of at most ``CPU_BATCH_NODES``
padded nodes one after the other, and as ``match-pairs`` runs it on the CPU by default: those calls
``--threads`` at a time, one torch thread each. Everything is timed interleaved (B=1, B=8, ..., B=1, ...)
after a warm-up; the ratio to B=1 (one pair per call on every thread) is the number to read. The table header names the
thread count, torch's CPU capability (``torch.backends.cpu.get_cpu_capability()``) and the load average.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Sequence

import numpy as np
import torch

#: (batch size, node cap of one matcher call: 0 = none, concurrent calls)
Config = tuple[int, int, int]


def _load() -> str:
    try:
        return f"{os.getloadavg()[0]:.1f}"
    except (AttributeError, OSError):
        return "n/a"


def configs_for(batch_sizes: Sequence[int], cap: int, threads: int) -> list[Config]:
    """The timed configurations: the first batch size alone, then each other one without ``cap``, with it,
    and with it and ``threads`` concurrent calls (match-pairs' CPU default)."""
    out: list[Config] = [(batch_sizes[0], 0, 1)]
    for b in batch_sizes[1:]:
        out.append((b, 0, 1))
        if cap:
            out.append((b, cap, 1))
            if threads > 1:
                out.append((b, cap, threads))
    return out


def run(batch_sizes: Sequence[int] = (1, 8), keypoints: int = 1024, lines: int = 150, pairs: int = 16,
        repeats: int = 3, threads: int = 2, batch_nodes: int | None = None) -> dict[str, object]:
    from lightgluestick.collection.match import CPU_BATCH_NODES, batch_groups, match_items
    from lightgluestick.matching import LightGlueStick

    from .matcher import synthetic_wireframe_pair

    torch.set_num_threads(threads)
    load = _load()
    cap = CPU_BATCH_NODES if batch_nodes is None else batch_nodes
    matcher = LightGlueStick(weights="aliked-lightglue-endpoints", depth_confidence=-1, width_confidence=-1).eval()
    items = [synthetic_wireframe_pair(keypoints, lines, seed=s) for s in range(pairs)]
    nodes = [int(it["keypoints0"].shape[1]) for it in items]
    configs = configs_for(batch_sizes, cap, threads)

    def run_all(c: Config) -> list[dict[str, np.ndarray]]:
        b, n, w = c
        out: list[dict[str, np.ndarray]] = []
        for s in range(0, len(items), b):
            out.extend(match_items(matcher, items[s:s + b], n, w))
        return out

    def calls(c: Config) -> int:
        b, n, _ = c
        return sum(len(batch_groups(items[s:s + b], n)) for s in range(0, len(items), b))

    results = {c: run_all(c) for c in configs}  # warm-up, and the agreement check
    ref = results[configs[0]]
    agree = {}
    for c in configs[1:]:
        same = all(np.array_equal(r["matches0"], o["matches0"]) and np.array_equal(r["line_matches0"], o["line_matches0"])
                   for r, o in zip(ref, results[c], strict=True))
        dmax = max(float(np.abs(r["matching_scores0"] - o["matching_scores0"]).max()) for r, o in zip(ref, results[c], strict=True))
        agree[c] = (same, dmax)
    times: dict[Config, list[float]] = {c: [] for c in configs}
    for _ in range(repeats):
        for c in configs:
            t0 = time.perf_counter()
            run_all(c)
            times[c].append(time.perf_counter() - t0)
    med = {c: statistics.median(v) for c, v in times.items()}
    return {"median_s": med, "agree": agree, "load": load, "nodes": (min(nodes), max(nodes)), "pairs": pairs,
            "keypoints": keypoints, "lines": lines, "threads": threads, "repeats": repeats,
            "calls": {c: calls(c) for c in configs}}


def format_table(res: dict[str, object]) -> str:
    med: dict[Config, float] = res["median_s"]  # type: ignore[assignment]
    cs = list(med)
    base = res["pairs"] / med[cs[0]]  # type: ignore[operator]
    cap = torch.backends.cpu.get_cpu_capability() if hasattr(torch.backends, "cpu") else "n/a"
    lo, hi = res["nodes"]  # type: ignore[misc]
    rows = [
        f"CPU, {res['threads']} thread(s), torch {torch.__version__}, CPU capability {cap}, load average {res['load']} at the start; "
        f"{res['pairs']} synthetic pairs of {res['keypoints']} keypoints + {res['lines']} lines ({lo}-{hi} nodes), "
        f"median of {res['repeats']} interleaved runs",
        "",
        "| batch size | nodes per call | matcher calls | calls at once (threads each) | pairs/s | ms per pair | vs B=1 |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    t = int(res["threads"])  # type: ignore[call-overload]
    for c in cs:
        b, n, w = c
        pps = res["pairs"] / med[c]  # type: ignore[operator]
        rows.append(f"| {b} | {f'<= {n:d}' if n else 'no cap'} | {res['calls'][c]} | {w} ({max(1, t // w)}) | "  # type: ignore[index]
                    f"{pps:.2f} | {1e3 / pps:.0f} | {pps / base:.2f} |")
    for (b, n, w), (same, dmax) in res["agree"].items():  # type: ignore[union-attr]
        rows.append(f"\nB={b} ({f'<= {n:d} nodes' if n else 'no cap'}, {w} at once) against B={cs[0][0]}: matches "
                    f"{'identical' if same else 'DIFFERENT'}, max |score difference| {dmax:.1e}")
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench pairs", description=__doc__.split("\n")[0])
    p.add_argument("--batch-sizes", default="1,8", help="comma-separated, the first is the reference (default 1,8)")
    p.add_argument("--batch-nodes", type=int, default=None,
                   help="node cap of the capped rows (default: match-pairs' CPU default; 0: no capped rows)")
    p.add_argument("--keypoints", type=int, default=1024)
    p.add_argument("--lines", type=int, default=150)
    p.add_argument("--pairs", type=int, default=16)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args(list(argv) if argv is not None else None)
    try:
        bs = [int(x) for x in a.batch_sizes.split(",") if x]
    except ValueError:
        p.error(f"--batch-sizes must be integers, got {a.batch_sizes!r}")
    if not bs or min(bs) < 1 or a.pairs < 1 or a.repeats < 1 or a.threads < 1 or a.keypoints < 0 or a.lines < 1:
        p.error("batch sizes, --pairs, --repeats, --threads and --lines must be >= 1, --keypoints >= 0")
    if a.batch_nodes is not None and a.batch_nodes < 0:
        p.error(f"--batch-nodes must be >= 0, got {a.batch_nodes}")
    print(format_table(run(bs, a.keypoints, a.lines, a.pairs, a.repeats, a.threads, a.batch_nodes)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
