"""Command line (layer 7): ``lightgluestick {match,demo,extract,match-pairs,to-colmap,reconstruct,web,licences}``,
``lightgluestick export {onnx}`` and the groups other distributions add (``eval``, ``train`` from lightgluestick-lab,
through the ``lightgluestick.commands`` entry point group), one row of :func:`commands` each.

Bad input (unreadable or missing files, tiny images, unknown options) and a refusing environment (a full disk,
a write not permitted, an output another process is writing) give one line naming the path on stderr, exit
code 2; an unexpected failure one line, exit code 1 (``LIGHTGLUESTICK_DEBUG=1``: the traceback). Nothing else
in the package imports this.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

PROG = "lightgluestick"
from . import options  # noqa: E402  (light: argparse and the stdlib only)
from .argtypes import count_arg  # noqa: E402  (light: argparse only)
from .durable import check_output_file, same_file, storage_error, write_atomically  # noqa: E402  (light: stdlib only)
from .paths import ASSETS, DEMO_PAIR  # noqa: E402,F401  (DEMO_PAIR: part of the CLI module's API)


class UsageError(Exception):
    """Bad command-line input: reported in one line, exit code 2."""


class _DefaultsFormatter(argparse.HelpFormatter):
    """Help that ends an option's text with ``(default: X)`` when the option is not required, its default
    is neither None nor SUPPRESS, and the text does not state a default itself."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.required or action.default is None or action.default is argparse.SUPPRESS:
            return text
        if "%(default)" in text or "default:" in text.lower() or "(default" in text.lower():
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"
        return text


class _Parser(argparse.ArgumentParser):
    """The parser class of every (sub)command: help shows the defaults; an error is one line, exit code 2."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _DefaultsFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # one line instead of usage + message
        raise UsageError(f"{message} (see '{self.prog} --help')")


class _VersionAction(argparse.Action):
    """``--version``: the version and the owning distribution on stdout, a warning on stderr when several
    distributions claim the import name (:func:`lightgluestick.install.version_report`); exit 0."""

    def __call__(self, parser, namespace, values, option_string=None):
        from .install import version_report

        line, warning = version_report()
        print(line)
        if warning:
            print(warning, file=sys.stderr)
        parser.exit(0)


def _add_match_options(p: argparse.ArgumentParser) -> None:
    """Options of ``match`` / ``demo``; defaults are read from :class:`FrontendConfig` (one place)."""
    from .frontend import FrontendConfig

    d = FrontendConfig()
    p.add_argument("--out", default=None, help="folder for the PNG plots (None: ./lightgluestick_out)")
    p.add_argument("--json", default=None, metavar="FILE|-", help="write the matches as JSON to FILE, or '-' for stdout")
    options.add_weights(p)
    options.add_frontend_options(p, d)
    options.add_depth_confidence(p)
    options.add_width_confidence(p)
    options.add_precision(p, d.precision)
    p.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    p.add_argument("--backend", default=None, choices=["torch", "onnxruntime"],
                   help="matcher backend (default: torch; --onnx implies onnxruntime). onnxruntime runs a fixed "
                        "depth (no early exit or pruning) and needs pip install \".[onnx]\"")
    p.add_argument("--onnx", default=None, metavar="FILE",
                   help="ONNX matcher from 'lightgluestick export onnx' (default with --backend onnxruntime: "
                        "export the matcher once into the cache)")
    options.add_rotations(p, "also match image 1 after each of these turns and keep the best (None: image 1 "
                              "as given, one pass); results stay in image 1's pixels as given")


def _add_extract_options(p: argparse.ArgumentParser) -> None:
    """Options of ``extract``; front-end defaults are read from :class:`FrontendConfig` (one place)."""
    from .frontend import add_frontend_arguments

    p.add_argument("--images", required=True, metavar="DIR", help="images folder (names are paths relative to it)")
    p.add_argument("--image-list", default=None, metavar="FILE",
                   help="file naming the images to use, one per line (None: every image file under DIR)")
    p.add_argument("--out", required=True, metavar="FILE", help="features HDF5 file to write or complete")
    add_frontend_arguments(p, num_workers=True)
    p.add_argument("--flush-every", type=count_arg("--flush-every", 1), default=8,
                   help="images per durable write: a killed run loses at most these")
    options.add_rotations(p, "decide each image's turn once, against the first image (kept at 0), and store "
                              "its features in the given image's pixels with the turn recorded (None: as given)")
    p.add_argument("--overwrite", action="store_true", help="replace an output written with another configuration")
    _add_rank_options(p)


def _add_rank_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--threads", type=count_arg("--threads", 1), default=None,
                   help="torch threads (default: unchanged; under torchrun the CPU cores / number of ranks)")
    p.add_argument("--timeout", type=_seconds("--timeout"), default=None, metavar="SECONDS",
                   help="under torchrun: how long a rank waits for the others before it gives up (default 1800)")


def _add_match_pairs_options(p: argparse.ArgumentParser) -> None:
    import inspect

    from .collection.match import match_pairs
    from .options import add_depth_confidence, add_device, add_weights

    p.add_argument("--features", required=True, metavar="FILE", help="features file written by 'extract'")
    p.add_argument("--pairs", required=True, metavar="FILE|exhaustive|sequential:N",
                   help="pairs file ('name0 name1' per line), 'exhaustive' or 'sequential:N'")
    p.add_argument("--out", required=True, metavar="FILE", help="matches HDF5 file to write or complete")
    p.add_argument("--batch-size", type=count_arg("--batch-size", 1), default=None,
                   help="pairs per durable write and, up to --batch-nodes, per matcher call (None: 8)")
    p.add_argument("--batch-nodes", type=count_arg("--batch-nodes", 0), default=None,
                   help="cap on the padded nodes of one matcher call (pairs x largest node count); larger "
                        "batches are matched in parts (None: 2048 on the CPU, no cap on CUDA; 0: no cap)")
    add_weights(p)
    add_depth_confidence(p, inspect.signature(match_pairs).parameters["depth_confidence"].default, none="off")
    add_device(p, more="; cuda:LOCAL_RANK under torchrun")
    options.add_rotations(p, "the turns the features were extracted with ('extract --rotations'): checked, "
                              "the turns themselves are decided by extract")
    p.add_argument("--overwrite", action="store_true", help="replace an output written with another configuration")
    _add_rank_options(p)


def _seconds(name):
    """argparse type: a number of seconds > 0."""
    def parse(s):
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number of seconds, got {s!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"{name} must be > 0, got {s}")
        return v
    return parse


def _add_match_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("image0", help="first image (path)")
    p.add_argument("image1", help="second image (path)")
    _add_match_options(p)


def _add_licences_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--check", action="store_true", help="exit 1 if a GPL/AGPL or unknown licence is found")


class _Here:
    """A command whose code lives in this module (same interface as a command module)."""

    def __init__(self, add_arguments, run):
        self.add_arguments, self.run = add_arguments, run


#: group -> (help, the noun of its subcommands); a group appears once a row of :func:`commands` names it
GROUPS = {
    "eval": ("evaluations", "task"),
    "train": ("training", "step"),
    "export": ("the matcher in other formats", "format"),
}


def commands() -> list:
    """Every subcommand: ``(group or None, name, module, help)``. ``module`` is the dotted name of a module
    with ``add_arguments(parser)`` (its options) and ``run(args) -> int`` (its body; bad input raises
    ValueError), imported only when its command is parsed (so ``--help`` and every command start without
    the others' imports), or an object with the two (the commands of this file). A new command is one row."""
    return [
        (None, "match", _Here(_add_match_arguments, _run_match_command), "match two images, write plots and JSON"),
        (None, "demo", _Here(_add_match_options, _run_demo), "match the shipped example pair and write the plots"),
        (None, "extract", _Here(_add_extract_options, _run_extract),
         "features + wireframes of every image of a folder into one HDF5 file"),
        (None, "match-pairs", _Here(_add_match_pairs_options, _run_match_pairs),
         "match image pairs from a features file into one HDF5 file"),
        (None, "to-colmap", "lightgluestick.collection.to_colmap_cli",
         "keypoints and matches of extract / match-pairs into a COLMAP database"),
        (None, "reconstruct", "lightgluestick.collection.reconstruct_cli",
         "extract, match, to-colmap and COLMAP's incremental mapping of a folder"),
        ("export", "onnx", "lightgluestick.matching.onnx",
         "the matcher as an ONNX graph (fixed depth: no early exit, no pruning)"),
        (None, "web", "lightgluestick.web",
         "a local page to match two images in a browser (needs pip install \"lightgluestick[web]\")"),
        (None, "licences", _Here(_add_licences_arguments, _run_licences),
         "licences of every runtime dependency and weight file"),
    ] + lab_commands()


#: the entry point group through which other distributions (the lab) add rows to :func:`commands`
ENTRY_POINT_GROUP = "lightgluestick.commands"

#: the groups whose commands live in lightgluestick-lab, and how to get them
LAB_GROUPS = ("eval", "train")
LAB_INSTALL = "pip install -e lab (from a checkout of the repository) or pip install lightgluestick-lab"


def lab_commands() -> list:
    """Rows of every installed ``lightgluestick.commands`` entry point (a callable returning rows in the
    format of :func:`commands`); none without the lab."""
    from importlib.metadata import entry_points

    rows = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        rows.extend(ep.load()())
    return rows


def _selected(argv: list[str], rows) -> set:
    """The ``(group, name)`` of the command that ``argv`` names (empty when none is named yet)."""
    words = []
    for a in argv:
        if a.startswith("-") or len(words) == 2:
            break
        words.append(a)
    if not words:
        return set()
    if any(g is None and n == words[0] for g, n, _, _ in rows):
        return {(None, words[0])}
    return {(words[0], words[1])} if len(words) == 2 else set()


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The whole tree: top-level commands and groups (``eval``, ``train``, ...) of subcommands. With
    ``argv``, only the command it names gets its options (the others' modules are not imported)."""
    from . import __version__

    parser = _Parser(prog=PROG, description="Joint point and line-segment matching (LightGlueStick).")
    parser.add_argument("--version", action=_VersionAction, nargs=0,
                        help=f"show the version ({PROG} {__version__}), the distribution that owns the package, and exit")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    rows = commands()
    chosen = None if argv is None else _selected(list(argv), rows)
    groups = {}
    for group, name, target, help_text in rows:
        if group is not None and group not in groups:
            if group not in GROUPS:
                raise RuntimeError(f"command {group} {name}: add {group!r} to cli.GROUPS")
            what, noun = GROUPS[group]
            names = [n for g, n, _, _ in rows if g == group]
            g = sub.add_parser(group, help=f"{what}: {', '.join(names)}",
                               description=f"{what}; {noun}s: {', '.join(names)} ('{PROG} {group} {noun.upper()} --help' for each)")
            g.set_defaults(_group=(group, noun, names))
            groups[group] = g.add_subparsers(dest=f"{group}_{noun}", parser_class=_Parser, metavar=noun.upper())
        p = (sub if group is None else groups[group]).add_parser(name, help=help_text, description=help_text)
        if chosen is None or (group, name) in chosen:
            module = importlib.import_module(target) if isinstance(target, str) else target
            module.add_arguments(p)
            p.set_defaults(_run=module.run, _prog=p.prog, _parser=p)
    return parser


def _check_device(device: str | None) -> None:
    if device is None:
        return
    from .frontend import resolve_device

    try:
        resolve_device(device)
    except ValueError as exc:
        raise UsageError(f"--device: {exc}") from None


def _require(check, flag: str) -> None:
    """``check()`` (an optional extra's ``require_*``); its ImportError (the install hint) as a UsageError."""
    try:
        check()
    except ImportError as exc:
        raise UsageError(f"{flag}: {exc}") from None


def _ranked(run, *args, timeout=None, **kwargs):
    """``(report, None)`` of ``run(*args, **kwargs)`` (``timeout_s=timeout`` when given), or ``(None, exit
    code)`` where this torchrun rank does not report: another rank failed (1, said here) or it is not rank 0."""
    from .collection.distributed import RankFailure

    try:
        report = run(*args, **kwargs, **({} if timeout is None else {"timeout_s": timeout}))
    except RankFailure as exc:  # another rank failed or cannot be reached (not an internal error)
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return None, 1
    return (report, None) if report.rank == 0 else (None, 0)


def _writable_target(path: Path, what: str, kind: str | None = None) -> None:
    """:func:`lightgluestick.durable.check_output_file`, its ValueError as a UsageError."""
    try:
        check_output_file(path, what, kind)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _check_outputs(args, images) -> None:
    """Every output is checked before any work: never an input image, never another output of this
    command (``--json`` one of the plots), always writable."""
    from .pipeline import MatchResult

    inputs = [Path(i) for i in images]
    to_file = args.json is not None and args.json != "-"
    if to_file and not args.no_plots:
        for name in MatchResult.PLOT_NAMES:
            plot = Path(args.out) / f"{name}.png"
            if same_file(Path(args.json), plot):
                raise UsageError(f"--json '{args.json}' is the plot '{plot}' of --out: the two outputs would "
                                 f"overwrite each other; choose another --json file or --out folder")
    if to_file:
        target = Path(args.json)
        for i in inputs:
            if same_file(target, i):
                raise UsageError(f"--json '{target}' is the input image '{i}': refusing to overwrite an input")
        _writable_target(target, "--json", "json")
    if not args.no_plots:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out '{out}' is a file, not a folder")
        for name in MatchResult.PLOT_NAMES:
            target = out / f"{name}.png"
            for i in inputs:
                if same_file(target, i):
                    raise UsageError(f"--out '{out}' would overwrite the input image '{i}' ({name}.png): "
                                     "choose another folder")
            if target.exists() and not os.access(target, os.W_OK):
                raise UsageError(f"--out: '{target}' is not writable")
            if target.exists():
                _writable_target(target, "--out", "png")
        probe = Path(os.path.abspath(out))
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        if not probe.is_dir():
            raise UsageError(f"--out '{out}': '{probe}' (in its path) is a file, not a folder")
        if not os.access(probe, os.W_OK):
            raise UsageError(f"--out: folder '{probe}' is not writable")


def _run_match(args, image0, image1) -> int:
    from .io import check_image_file
    from .pipeline import Pipeline

    if args.out is None:
        if args.json == "-":  # the JSON on stdout is the output: no plots unless --out names a folder
            args.no_plots = True
        args.out = "lightgluestick_out"
    for path in (image0, image1):
        check_image_file(path)  # fail fast, with the file's name, before any model is built (no decoding)
    _check_device(args.device)
    _check_outputs(args, (image0, image1))
    if args.lines == "pytlsd":
        from .lines.lsd import require_pytlsd  # the install hint, before any work

        _require(require_pytlsd, "--lines pytlsd")
    backend = args.backend or ("onnxruntime" if args.onnx is not None else "torch")
    if args.onnx is not None and backend != "onnxruntime":
        raise UsageError("--onnx FILE runs the matcher with --backend onnxruntime, not torch")
    if backend == "onnxruntime":
        from .matching.onnx import require_onnxruntime

        _require(require_onnxruntime, "--backend onnxruntime")
        if args.onnx is not None and not Path(args.onnx).is_file():
            raise UsageError(f"--onnx: file not found: '{args.onnx}'")
    pipe = Pipeline(features=args.features, weights=args.weights, lines=args.lines,
                    max_keypoints=args.max_keypoints, max_lines=args.max_lines,
                    depth_confidence=args.depth_confidence, width_confidence=args.width_confidence,
                    resize=args.resize or None, precision=args.precision,
                    device=args.device, superpoint_weights=args.superpoint_weights,
                    backend=backend, onnx_path=args.onnx)
    result = pipe.match(str(image0), str(image1), rotations=args.rotations)
    log = sys.stderr if args.json == "-" else sys.stdout
    print(f"{len(result.point_matches)} point matches, {len(result.line_matches)} line matches "
          f"({len(result.lines0)}/{len(result.lines1)} segments, {len(result.keypoints0)}/{len(result.keypoints1)} nodes); "
          + ", ".join(f"{k} {v:.0f} ms" for k, v in result.timings_ms.items()), file=log)
    if args.rotations is not None:
        tried = ", ".join(f"{t['rotation']}: {t['point_matches']}+{t['line_matches']} ({t['score']:.1f})"
                          for t in result.rotation_search)
        print(f"rotation1 {result.rotation1} (image 1 turned counter-clockwise by {result.rotation1} degrees was "
              f"matched; coordinates are in image 1 as given)" + (f"; turns tried, point+line matches (score): {tried}"
                                                                  if tried else ""), file=log)
    if args.json == "-":
        print(result.to_json())
    elif args.json is not None:
        write_atomically(args.json, result.to_json())  # a full disk keeps the previous file whole
        print(f"wrote {args.json}", file=log)
    if not args.no_plots:
        enough = len(result.point_matches) + len(result.line_matches) >= 4
        paths = result.plot(Path(args.out), inliers=result.estimate_homography(seed=0)[1] if enough else None)
        print("wrote " + ", ".join(paths.values()), file=log)
    return 0


def _run_extract(args) -> int:
    from .collection import extract_features, failure_summary

    _check_device(args.device)
    out = Path(args.out)
    _writable_target(out, "--out")  # its kind (HDF5) is checked by the store, after the inputs are named
    if args.lines == "pytlsd":
        from .lines.lsd import require_pytlsd

        _require(require_pytlsd, "--lines pytlsd")
    opts = dict(features=args.features, lines=args.lines, max_keypoints=args.max_keypoints,
                max_lines=args.max_lines, resize=args.resize or None, device=args.device)
    if args.superpoint_weights is not None:
        opts["superpoint_weights"] = args.superpoint_weights
    report, code = _ranked(extract_features, args.images, out, image_list=args.image_list,
                           num_workers=args.num_workers, flush_every=args.flush_every, overwrite=args.overwrite,
                           threads=args.threads, rotations=args.rotations, timeout=args.timeout, **opts)
    if report is None:
        return code
    changed = f", {len(report.changed)} extracted again: the image file changed" if report.changed else ""
    print(f"extracted {len(report.extracted)} image(s) in {report.seconds:.1f} s "
          f"({len(report.skipped)} already in the file{changed}); wrote {out}")
    if report.ignored:
        from .collection.extract import ignored_summary

        print(f"{PROG}: warning: {ignored_summary(report.ignored)}", file=sys.stderr)
    if report.failed:
        print(f"{PROG}: warning: {failure_summary(report.failed)}", file=sys.stderr)
    return 0


def _run_match_pairs(args) -> int:
    from .collection import match_pairs, skipped_summary

    _check_device(args.device)
    out = Path(args.out)
    if same_file(out, Path(args.features)):  # an input is named as such, before the output's own checks
        raise UsageError(f"--out '{out}' is the features file: refusing to overwrite an input")
    if Path(args.pairs).is_file() and same_file(out, Path(args.pairs)):
        raise UsageError(f"--out '{out}' is the pairs file: refusing to overwrite an input")
    _writable_target(out, "--out", "hdf5")
    report, code = _ranked(match_pairs, args.features, args.pairs, out, batch_size=args.batch_size,
                           batch_nodes=args.batch_nodes, weights=args.weights,
                           depth_confidence=args.depth_confidence, device=args.device, overwrite=args.overwrite,
                           threads=args.threads, rotations=args.rotations, timeout=args.timeout)
    if report is None:
        return code
    rate = len(report.matched) / report.seconds if report.seconds > 0 else 0.0
    redone = f", {len(report.redone)} matched again: their features changed" if report.redone else ""
    print(f"matched {len(report.matched)} pair(s) in {report.seconds:.1f} s ({rate:.2f} pairs/s, "
          f"{len(report.already)} already in the file{redone}); wrote {out}")
    if report.skipped:
        print(f"{PROG}: warning: {skipped_summary(report.skipped)}", file=sys.stderr)
    return 0


def _run_match_command(args) -> int:
    return _run_match(args, args.image0, args.image1)


def _run_demo(args) -> int:
    if args.out is None:
        args.out = "lightgluestick_demo"
    return _run_match(args, *DEMO_PAIR)


def _run_licences(args) -> int:
    from . import licences

    infos = licences.runtime_distributions()
    print(licences.markdown_table(infos))
    problems = licences.audit(infos)
    for p in problems:
        print(f"problem: {p}", file=sys.stderr)
    return 1 if (args.check and problems) else 0


def _dispatch(args, parser) -> int:
    run = getattr(args, "_run", None)
    if run is not None:
        return int(run(args) or 0)
    group = getattr(args, "_group", None)
    if group is not None:  # a group without its subcommand
        name, noun, names = group
        raise UsageError(f"{name} needs a {noun}: {', '.join(names)} (see '{PROG} {name} --help')")
    parser.print_help(sys.stderr)
    return 2


def _lab_missing(argv: list[str], rows) -> str | None:
    """The one-line message for a lab group (``train``, ``eval``) named while the lab is not installed."""
    if argv and argv[0] in LAB_GROUPS and not any(g == argv[0] for g, _, _, _ in rows):
        return f"'{PROG} {argv[0]}' comes with lightgluestick-lab: {LAB_INSTALL}"
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    missing = _lab_missing(argv, commands())
    if missing is not None:
        print(f"{PROG}: error: {missing}", file=sys.stderr)
        return 2
    parser = build_parser(argv)
    debug = os.environ.get("LIGHTGLUESTICK_DEBUG") == "1"
    args = None
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:  # named by the deepest command given, not the top level
            raise UsageError(f"unrecognized arguments: {' '.join(extra)} (see '{getattr(args, '_prog', PROG)} --help')")
        return _dispatch(args, parser)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # never a traceback for users; LIGHTGLUESTICK_DEBUG=1 shows it
        if debug:
            raise
        return _failure(exc, args)


def _failure(exc: Exception, args: argparse.Namespace | None) -> int:
    """Report ``exc`` in one line: bad input (ValueError, TypeError, a missing file, the ImportError of an
    extra to install) and a refusing environment (full disk, permissions: :func:`storage_error`) exit 2;
    anything else (e.g. an import bug inside the package) is an internal error, exit 1."""
    err = None
    if isinstance(exc, (ValueError, TypeError, FileNotFoundError, IsADirectoryError, PermissionError, ImportError)):
        if not isinstance(exc, ImportError) or "pip install" in str(exc):
            err = _option_names(str(exc).splitlines()[0] if str(exc) else type(exc).__name__, args)
    elif isinstance(exc, OSError):
        err = storage_error(exc, getattr(exc, "filename", None) or "?")
    if err is None:
        return _internal_error(exc)
    print(f"{PROG}: error: {err}", file=sys.stderr)
    return 2


def _option_names(msg: str, args: argparse.Namespace | None) -> str:
    """``msg`` (an API error) in the command's terms: ``name=value`` becomes ``--name value`` and a bare
    ``multi_word`` API name becomes its option, for each option of the command that ran (``args._parser``)
    whose option string the message does not already hold."""
    import re

    parser = getattr(args, "_parser", None)
    if parser is None:
        return msg
    for action in parser._actions:
        longs = [o for o in action.option_strings if o.startswith("--")]
        dest = action.dest
        if not longs or not dest.isidentifier() or longs[0] in msg:
            continue
        opt = longs[0]
        msg = re.sub(rf"(?<![\w.'\-]){dest}=(['\"]?)([^\s,;:)'\"]*)\1", lambda m, o=opt: f"{o} {m.group(2)}", msg)
        if "_" in dest:
            msg = re.sub(rf"(?<![\w.'\-]){dest}(?![\w(])", opt, msg)
    return msg


def _internal_error(exc: BaseException) -> int:
    msg = str(exc).splitlines()[0] if str(exc) else ""
    print(f"{PROG}: internal error: {type(exc).__name__}: {msg} (set LIGHTGLUESTICK_DEBUG=1 for details)",
          file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
