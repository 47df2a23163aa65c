"""Plot a training run: ``python tools/plot_training.py RUN_DIR --out curve.png``.

Reads ``RUN_DIR/train_log.csv`` (per-step losses) and ``RUN_DIR/val_log.csv`` (validation AP),
written by ``lightgluestick train fit``, and draws the point/line training losses (with a running
mean) next to the validation point and line AP. Optional ``--init-val point_ap,line_ap`` adds the
initialisation's validation AP as step 0.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def _read(path: Path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows if r.get(k) not in (None, "")] for k in (rows[0] if rows else {})}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--out", type=Path, default=Path("training_curve.png"))
    ap.add_argument("--init-val", default=None, help="point_ap,line_ap of the initialisation (step 0)")
    ap.add_argument("--window", type=int, default=5)
    a = ap.parse_args(argv)

    import numpy as np
    from matplotlib.figure import Figure

    tr = _read(a.run_dir / "train_log.csv")
    va = _read(a.run_dir / "val_log.csv")
    fig = Figure(figsize=(9, 3.2), dpi=100)
    ax0, ax1 = fig.subplots(1, 2)
    for key, colour in (("point", "tab:blue"), ("line", "tab:orange")):
        x, y = np.array(tr["step"]), np.array(tr[key])
        ax0.plot(x, y, color=colour, alpha=0.3, linewidth=0.8)
        if len(y) >= a.window:
            k = np.ones(a.window) / a.window
            ax0.plot(x[a.window - 1:], np.convolve(y, k, mode="valid"), color=colour, label=f"{key} NLL")
    ax0.set_xlabel("step")
    ax0.set_ylabel("training loss (mean over layers)")
    ax0.legend(fontsize=8)
    steps = list(va.get("step", []))
    pap, lap = list(va.get("point_ap", [])), list(va.get("line_ap", []))
    if a.init_val:
        p0, l0 = (float(v) for v in a.init_val.split(","))
        steps, pap, lap = [0.0] + steps, [p0] + pap, [l0] + lap
    ax1.plot(steps, pap, "o-", color="tab:blue", label="point AP")
    ax1.plot(steps, lap, "o-", color="tab:orange", label="line AP")
    ax1.set_xlabel("step")
    ax1.set_ylabel("validation AP (%)")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
