"""``python -m lightgluestick_lab.bench NAME [options]``: benchmark tables (see each module's --help)."""

from __future__ import annotations

import importlib
import sys

BENCHES = ("matcher", "pipeline", "ransac", "lines", "train", "line_path", "pairs", "adaptivity", "onnx", "gpu", "rotation")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in BENCHES:
        print(f"usage: python -m lightgluestick_lab.bench {{{','.join(BENCHES)}}} [options]", file=sys.stderr)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    try:
        mod = importlib.import_module(f"lightgluestick_lab.bench.{argv[0]}")
    except ModuleNotFoundError as exc:
        print(f"error: benchmark {argv[0]!r} is not available ({exc})", file=sys.stderr)
        return 2
    return int(mod.main(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
