"""Command line (layer 7): ``lightgluestick {match,demo,extract,match-pairs,eval,train,export,licences}``.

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
from .paths import ASSETS, DEMO_PAIR  # noqa: E402,F401  (DEMO_PAIR: part of the CLI module's API)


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


def _limit(name):
    """``--max-keypoints`` / ``--max-lines``: one rule for both, -1 = no limit, 0 = none, N = at most N."""
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < -1:
            raise argparse.ArgumentTypeError(f"{name} must be -1 (no limit), 0 (none) or a positive count, got {v}")
        return None if v == -1 else v
    return parse


def _confidence_arg(what):
    def parse(s):
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {s!r}") from None
        if not (v == -1 or 0 < v <= 1):
            raise argparse.ArgumentTypeError(f"{what} must be -1 (off) or in (0, 1], got {v}")
        return v
    return parse


def _add_match_options(p: argparse.ArgumentParser) -> None:
    """Options of ``match`` / ``demo``; defaults are read from :class:`FrontendConfig` (one place)."""
    from .frontend import FEATURES, FrontendConfig

    d = FrontendConfig()
    p.add_argument("--out", default=None, help="folder for the PNG plots (None: ./lightgluestick_out)")
    p.add_argument("--json", default=None, metavar="FILE|-", help="write the matches as JSON to FILE, or '-' for stdout")
    p.add_argument("--features", default=d.features, choices=list(FEATURES), help="point features")
    p.add_argument("--weights", default=None, help="matcher checkpoint: name or path (None: the shipped default)")
    p.add_argument("--superpoint-weights", default=None, help="SuperPoint weights path (features=superpoint only)")
    p.add_argument("--lines", default=d.lines, choices=["opencv", "pytlsd"], help="line detector")
    p.add_argument("--max-keypoints", type=_limit("--max-keypoints"), default=d.max_keypoints,
                   help="keypoints per image: -1 no limit, 0 none (junctions only)")
    p.add_argument("--max-lines", type=_limit("--max-lines"), default=d.max_lines,
                   help="segments per image: -1 no limit, 0 none (points only)")
    p.add_argument("--depth-confidence", type=_confidence_arg("--depth-confidence"), default=None,
                   help="early exit: -1 off, e.g. 0.95 (None: the checkpoint's stored value)")
    p.add_argument("--width-confidence", type=_confidence_arg("--width-confidence"), default=None,
                   help="point pruning: -1 off, e.g. 0.99 (None: the checkpoint's stored value)")
    p.add_argument("--resize", type=_positive_int("--resize"), default=d.resize,
                   help="downscale so that the longer side is at most N px (0 or None: full size)")
    p.add_argument("--device", default=d.device, help="cpu, cuda, cuda:1, ... (None: cuda if available)")
    p.add_argument("--precision", default="fp32", choices=["fp32", "fp16", "bf16", "auto"],
                   help="matcher precision; auto: fp16 on CUDA, bf16 on a CPU only where it is faster, else fp32")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.add_argument("--backend", default=None, choices=["torch", "onnxruntime"],
                   help="matcher backend (default: torch; --onnx implies onnxruntime). onnxruntime runs a fixed "
                        "depth (no early exit or pruning) and needs pip install \".[onnx]\"")
    p.add_argument("--onnx", default=None, metavar="FILE",
                   help="ONNX matcher from 'lightgluestick export onnx' (default with --backend onnxruntime: "
                        "export the matcher once into the cache)")


def _at_least_one(name):
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {v}")
        return v
    return parse


def _add_extract_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--images", required=True, metavar="DIR", help="images folder (names are paths relative to it)")
    p.add_argument("--image-list", default=None, metavar="FILE",
                   help="file naming the images to use, one per line (default: every image file under DIR)")
    p.add_argument("--out", required=True, metavar="FILE", help="features HDF5 file to write or complete")
    p.add_argument("--features", default="aliked", choices=["aliked", "disk", "superpoint"])
    p.add_argument("--superpoint-weights", default=None, help="SuperPoint weights path (features=superpoint only)")
    p.add_argument("--lines", default="opencv", choices=["opencv", "pytlsd"], help="line detector")
    p.add_argument("--max-keypoints", type=_limit("--max-keypoints"), default=2048,
                   help="keypoints per image: -1 no limit, 0 none (junctions only)")
    p.add_argument("--max-lines", type=_limit("--max-lines"), default=250,
                   help="segments per image: -1 no limit, 0 none (points only)")
    p.add_argument("--resize", type=_positive_int("--resize"), default=None,
                   help="downscale so that the longer side is at most N px (0: full size)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1, ... (default: cuda if available)")
    p.add_argument("--num-workers", type=_positive_int("--num-workers"), default=2,
                   help="DataLoader processes that decode the images (0: none)")
    p.add_argument("--flush-every", type=_at_least_one("--flush-every"), default=8,
                   help="images per durable write: a killed run loses at most these")
    p.add_argument("--overwrite", action="store_true", help="replace an output written with another configuration")


def _add_match_pairs_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--features", required=True, metavar="FILE", help="features file written by 'extract'")
    p.add_argument("--pairs", required=True, metavar="FILE|exhaustive|sequential:N",
                   help="pairs file ('name0 name1' per line), 'exhaustive' or 'sequential:N'")
    p.add_argument("--out", required=True, metavar="FILE", help="matches HDF5 file to write or complete")
    p.add_argument("--batch-size", type=_at_least_one("--batch-size"), default=None,
                   help="pairs per matcher call (default: 8 on CUDA, 1 on the CPU, where batches do not pay)")
    p.add_argument("--weights", default=None, help="matcher checkpoint: name or path (default: shipped weights)")
    p.add_argument("--depth-confidence", type=_confidence_arg("--depth-confidence"), default=-1.0, help="early exit: -1 off, e.g. 0.95")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1, ... (default: cuda if available)")
    p.add_argument("--overwrite", action="store_true", help="replace an output written with another configuration")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(prog=PROG, description="Joint point and line-segment matching (LightGlueStick).")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    fmt = argparse.ArgumentDefaultsHelpFormatter
    m = sub.add_parser("match", help="match two images, write plots and JSON", formatter_class=fmt)
    m.add_argument("image0")
    m.add_argument("image1")
    _add_match_options(m)
    d = sub.add_parser("demo", help="match the shipped example pair and write the plots", formatter_class=fmt)
    _add_match_options(d)
    x = sub.add_parser("extract", help="features + wireframes of every image of a folder into one HDF5 file")
    _add_extract_options(x)
    mp = sub.add_parser("match-pairs", help="match image pairs from a features file into one HDF5 file")
    _add_match_pairs_options(mp)
    e = sub.add_parser("eval", help="evaluations: 'eval homography ...', 'eval pose ...', 'eval suite ...'",
                       description="tasks: homography, pose, suite ('lightgluestick eval TASK --help' for each)")
    e.add_argument("rest", nargs=argparse.REMAINDER)
    t = sub.add_parser("train", help="training: 'train export ...', 'train fit ...'",
                       description="steps: export, fit ('lightgluestick train STEP --help' for each)")
    t.add_argument("rest", nargs=argparse.REMAINDER)
    ex = sub.add_parser("export", help="export the matcher: 'export onnx OUT.onnx ...'",
                        description="formats: onnx ('lightgluestick export onnx --help')")
    exf = ex.add_subparsers(dest="export_format", parser_class=_Parser)
    from .matching import onnx as matcher_onnx

    matcher_onnx.add_arguments(exf.add_parser(
        "onnx", formatter_class=fmt, help="the matcher as an ONNX graph (fixed depth: no early exit, no pruning)",
        description="Export the LightGlueStick matcher to ONNX (opset 17) with dynamic numbers of keypoints, lines "
                    "and junctions, batch size 1. The graph runs a fixed depth: early exit and point pruning are off."))
    lic = sub.add_parser("licences", help="licences of every runtime dependency and weight file")
    lic.add_argument("--check", action="store_true", help="exit 1 if a GPL/AGPL or unknown licence is found")
    return parser


def _check_device(device: Optional[str]) -> None:
    if device is None:
        return
    from .pipeline import resolve_device

    try:
        resolve_device(device)
    except ValueError as exc:
        raise UsageError(f"--device: {exc}") from None


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


def _writable_target(path: Path, what: str) -> None:
    """``path`` (a file to write) can be written: not a folder, its folder exists and is writable."""
    if path.is_dir():
        raise UsageError(f"{what}: '{path}' is a folder, not a file")
    if path.exists() and not os.access(path, os.W_OK):
        raise UsageError(f"{what}: '{path}' is not writable")
    parent = path.resolve().parent
    if not parent.is_dir():
        raise UsageError(f"{what}: folder does not exist: '{parent}'")
    if not os.access(parent, os.W_OK):
        raise UsageError(f"{what}: folder is not writable: '{parent}'")


def _check_outputs(args, images) -> None:
    """Every output is checked before any work: never an input image, always writable."""
    inputs = [Path(i) for i in images]
    if args.json is not None and args.json != "-":
        target = Path(args.json)
        for i in inputs:
            if _same_file(target, i):
                raise UsageError(f"--json '{target}' is the input image '{i}': refusing to overwrite an input")
        _writable_target(target, "--json")
    if not args.no_plots:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out '{out}' is a file, not a folder")
        from .pipeline import MatchResult

        for name in MatchResult.PLOT_NAMES:
            target = out / f"{name}.png"
            for i in inputs:
                if _same_file(target, i):
                    raise UsageError(f"--out '{out}' would overwrite the input image '{i}' ({name}.png): "
                                     "choose another folder")
            if target.exists() and not os.access(target, os.W_OK):
                raise UsageError(f"--out: '{target}' is not writable")
        probe = out
        while not probe.exists():
            probe = probe.parent
        if not os.access(probe, os.W_OK):
            raise UsageError(f"--out: folder '{probe}' is not writable")


def _run_match(args, image0, image1) -> int:
    from .io import load_image
    from .pipeline import Pipeline

    if args.out is None:
        args.out = "lightgluestick_out"
    for path in (image0, image1):
        load_image(path)  # fail fast, with the file's name, before any model is built
    _check_device(args.device)
    _check_outputs(args, (image0, image1))
    if args.lines == "pytlsd":
        from .lines.lsd import require_pytlsd  # the install hint, before any work

        try:
            require_pytlsd()
        except ImportError as exc:
            raise UsageError(f"--lines pytlsd: {exc}") from None
    backend = args.backend or ("onnxruntime" if args.onnx is not None else "torch")
    if args.onnx is not None and backend != "onnxruntime":
        raise UsageError("--onnx FILE runs the matcher with --backend onnxruntime, not torch")
    if backend == "onnxruntime":
        from .matching.onnx import require_onnxruntime

        try:
            require_onnxruntime()
        except ImportError as exc:
            raise UsageError(f"--backend onnxruntime: {exc}") from None
        if args.onnx is not None and not Path(args.onnx).is_file():
            raise UsageError(f"--onnx: file not found: '{args.onnx}'")
    pipe = Pipeline(features=args.features, weights=args.weights, lines=args.lines,
                    max_keypoints=args.max_keypoints, max_lines=args.max_lines,
                    depth_confidence=args.depth_confidence, width_confidence=args.width_confidence,
                    resize=args.resize or None, precision=args.precision,
                    device=args.device, superpoint_weights=args.superpoint_weights,
                    backend=backend, onnx_path=args.onnx)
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
        paths = result.plot(Path(args.out))
        print("wrote " + ", ".join(paths.values()), file=log)
    return 0


def _run_extract(args) -> int:
    from .collection import extract_features, failure_summary

    _check_device(args.device)
    out = Path(args.out)
    _writable_target(out, "--out")
    if args.lines == "pytlsd":
        from .lines.lsd import require_pytlsd

        try:
            require_pytlsd()
        except ImportError as exc:
            raise UsageError(f"--lines pytlsd: {exc}") from None
    opts = dict(features=args.features, lines=args.lines, max_keypoints=args.max_keypoints,
                max_lines=args.max_lines, resize=args.resize or None, device=args.device)
    if args.superpoint_weights is not None:
        opts["superpoint_weights"] = args.superpoint_weights
    report = extract_features(args.images, out, image_list=args.image_list, num_workers=args.num_workers,
                              flush_every=args.flush_every, overwrite=args.overwrite, **opts)
    print(f"extracted {len(report.extracted)} image(s) in {report.seconds:.1f} s "
          f"({len(report.skipped)} already in the file); wrote {out}")
    if report.failed:
        print(f"{PROG}: warning: {failure_summary(report.failed)}", file=sys.stderr)
    return 0


def _run_match_pairs(args) -> int:
    from .collection import match_pairs, skipped_summary

    _check_device(args.device)
    out = Path(args.out)
    _writable_target(out, "--out")
    if _same_file(out, Path(args.features)):
        raise UsageError(f"--out '{out}' is the features file: refusing to overwrite an input")
    report = match_pairs(args.features, args.pairs, out, batch_size=args.batch_size, weights=args.weights,
                         depth_confidence=args.depth_confidence, device=args.device, overwrite=args.overwrite)
    rate = len(report.matched) / report.seconds if report.seconds > 0 else 0.0
    print(f"matched {len(report.matched)} pair(s) in {report.seconds:.1f} s ({rate:.2f} pairs/s, "
          f"{len(report.already)} already in the file); wrote {out}")
    if report.skipped:
        print(f"{PROG}: warning: {skipped_summary(report.skipped)}", file=sys.stderr)
    return 0


def _dispatch(args, parser) -> int:
    if args.command == "match":
        return _run_match(args, args.image0, args.image1)
    if args.command == "demo":
        if args.out is None:
            args.out = "lightgluestick_demo"
        return _run_match(args, *DEMO_PAIR)
    if args.command == "extract":
        return _run_extract(args)
    if args.command == "match-pairs":
        return _run_match_pairs(args)
    if args.command == "export":
        if args.export_format != "onnx":
            raise UsageError("export needs a format: 'lightgluestick export onnx OUT.onnx ...'")
        from .matching import onnx as matcher_onnx

        try:
            return matcher_onnx.run(args)
        except ImportError as exc:
            raise UsageError(f"export onnx: {exc}") from None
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
