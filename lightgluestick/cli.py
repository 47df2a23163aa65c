"""Command line (layer 7): ``lightgluestick {match,demo,eval,train,licences}``.

Bad input (unreadable or missing files, directories, empty or tiny images, unknown options) gives a
one-line message on stderr and exit code 2; an unexpected failure gives a one-line message and exit
code 1 (set ``LIGHTGLUESTICK_DEBUG=1`` for the traceback). Nothing else in the package imports this.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import List, Optional

PROG = "lightgluestick"
ASSETS = Path(__file__).resolve().parent / "assets"
DEMO_PAIR = (ASSETS / "DSC_0410.JPG", ASSETS / "DSC_0411.JPG")


class UsageError(Exception):
    """Bad command-line input: reported in one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _positive_int(name):
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < 0:
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {v}")
        return v
    return parse


def _confidence(s):
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"depth confidence must be a number, got {s!r}") from None
    if not (v == -1 or 0 < v <= 1):
        raise argparse.ArgumentTypeError(f"depth confidence must be -1 (off) or in (0, 1], got {v}")
    return v


def _add_match_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default=None, help="folder for the PNG plots (default: ./lightgluestick_out)")
    p.add_argument("--json", default=None, metavar="FILE|-", help="write the matches as JSON to FILE, or '-' for stdout")
    p.add_argument("--features", default="aliked", choices=["aliked", "disk", "superpoint"])
    p.add_argument("--weights", default=None, help="matcher checkpoint: name or path (default: shipped weights)")
    p.add_argument("--superpoint-weights", default=None, help="SuperPoint weights path (features=superpoint only)")
    p.add_argument("--lines", default="opencv", choices=["opencv", "pytlsd"], help="line detector")
    p.add_argument("--max-keypoints", type=_positive_int("--max-keypoints"), default=2048)
    p.add_argument("--max-lines", type=_positive_int("--max-lines"), default=250)
    p.add_argument("--depth-confidence", type=_confidence, default=-1.0, help="early exit: -1 off, e.g. 0.95")
    p.add_argument("--resize", type=_positive_int("--resize"), default=None, help="longer image side in px")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1, ... (default: cuda if available)")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Joint point and line-segment matching (LightGlueStick).")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    m = sub.add_parser("match", help="match two images, write plots and JSON")
    m.add_argument("image0")
    m.add_argument("image1")
    _add_match_options(m)
    d = sub.add_parser("demo", help="match the shipped example pair and write the plots")
    _add_match_options(d)
    e = sub.add_parser("eval", help="evaluations: 'eval homography ...', 'eval pose ...', 'eval suite ...'",
                       add_help=False)
    e.add_argument("rest", nargs=argparse.REMAINDER)
    t = sub.add_parser("train", help="training: 'train export ...', 'train fit ...'", add_help=False)
    t.add_argument("rest", nargs=argparse.REMAINDER)
    lic = sub.add_parser("licences", help="licences of every runtime dependency and weight file")
    lic.add_argument("--check", action="store_true", help="exit 1 if a GPL/AGPL or unknown licence is found")
    return parser


def _check_device(device: Optional[str]) -> None:
    if device is None:
        return
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise UsageError(f"invalid --device {device!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: CUDA is not available on this machine")


def _run_match(args, image0, image1) -> int:
    from .io import load_image
    from .pipeline import Pipeline

    for path in (image0, image1):
        load_image(path)  # fail fast, with the file's name, before any model is built
    _check_device(args.device)
    if args.json is not None and args.json != "-":
        parent = Path(args.json).resolve().parent
        if not parent.is_dir():
            raise UsageError(f"--json: folder does not exist: '{parent}'")
    pipe = Pipeline(features=args.features, weights=args.weights, lines=args.lines,
                    max_keypoints=args.max_keypoints, max_lines=args.max_lines,
                    depth_confidence=args.depth_confidence, resize=args.resize or None,
                    device=args.device, superpoint_weights=args.superpoint_weights)
    result = pipe.match(str(image0), str(image1))
    log = sys.stderr if args.json == "-" else sys.stdout
    print(f"{len(result.point_matches)} point matches, {len(result.line_matches)} line matches "
          f"({len(result.lines0)}/{len(result.lines1)} segments, {len(result.keypoints0)}/{len(result.keypoints1)} nodes); "
          + ", ".join(f"{k} {v:.0f} ms" for k, v in result.timings_ms.items()), file=log)
    if args.json == "-":
        print(result.to_json())
    elif args.json is not None:
        result.to_json(args.json)
        print(f"wrote {args.json}", file=log)
    if not args.no_plots:
        out = Path(args.out or "lightgluestick_out")
        paths = result.plot(out)
        print("wrote " + ", ".join(paths.values()), file=log)
    return 0


def _dispatch(args, parser) -> int:
    if args.command == "match":
        return _run_match(args, args.image0, args.image1)
    if args.command == "demo":
        if args.out is None:
            args.out = "lightgluestick_demo"
        return _run_match(args, *DEMO_PAIR)
    if args.command == "licences":
        from . import licences

        infos = licences.runtime_distributions()
        print(licences.markdown_table(infos))
        problems = licences.audit(infos)
        for p in problems:
            print(f"problem: {p}", file=sys.stderr)
        return 1 if (args.check and problems) else 0
    if args.command == "eval":
        rest = list(args.rest)
        if not rest or rest[0] not in ("homography", "pose", "suite"):
            raise UsageError("eval needs a task: 'lightgluestick eval homography ...', 'eval pose ...' or 'eval suite ...'")
        if rest[0] == "suite":
            from .eval import suite

            return int(suite.main_suite(rest[1:]) or 0)
        from .eval import run

        fn = run.main_homography if rest[0] == "homography" else run.main_pose
        return int(fn(rest[1:]) or 0)
    if args.command == "train":
        rest = list(args.rest)
        if not rest or rest[0] not in ("export", "fit"):
            raise UsageError("train needs a step: 'lightgluestick train export ...' or 'train fit ...'")
        from . import train

        fn = train.main_export if rest[0] == "export" else train.main_train
        return int(fn(rest[1:]) or 0)
    parser.print_help(sys.stderr)
    return 2


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    debug = os.environ.get("LIGHTGLUESTICK_DEBUG") == "1"
    try:
        args = parser.parse_args(argv)
        return _dispatch(args, parser)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, TypeError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        if debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"{PROG}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # never a traceback for users; LIGHTGLUESTICK_DEBUG=1 shows it
        if debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else ""
        print(f"{PROG}: internal error: {type(exc).__name__}: {msg} (set LIGHTGLUESTICK_DEBUG=1 for details)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
