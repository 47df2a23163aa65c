"""``lightgluestick reconstruct``: extract, pairs, match-pairs, to-colmap and COLMAP's incremental mapping
of a small image collection (:func:`~lightgluestick.collection.colmap.reconstruct`). ``add_arguments`` /
``run`` for the CLI; the front-end defaults are read from :class:`~lightgluestick.frontend.FrontendConfig`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .. import options
from ..argtypes import count_arg
from ..durable import check_output_file, same_file, write_atomically
from .colmap import reconstruct
from .to_colmap_cli import add_colmap_arguments, colmap_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..frontend import add_frontend_arguments
    from ..options import add_weights

    p.add_argument("--images", required=True, metavar="DIR", help="images folder (names are paths relative to it)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder: features.h5, matches.h5, database.db, sparse/0/ (the largest model)")
    p.add_argument("--image-list", default=None, metavar="FILE",
                   help="file naming the images to use, one per line (None: every image file under DIR)")
    p.add_argument("--pairs", default="exhaustive", metavar="exhaustive|sequential:N|FILE",
                   help="which pairs to match: all, each image with its next N (sorted names), or a pairs file")
    g = p.add_argument_group("front-end (as in 'extract')")
    add_frontend_arguments(g, num_workers=True)
    options.add_rotations(g, "decide each image's turn once, against the first image (kept at 0), as "
                              "'extract --rotations' (None: every image as given)")
    m = p.add_argument_group("matching (as in 'match-pairs')")
    add_weights(m)
    m.add_argument("--batch-size", type=count_arg("--batch-size", 1), default=None,
                   help="pairs per durable write and, up to 2048 padded nodes on the CPU, per matcher call (None: 8)")
    c = p.add_argument_group("COLMAP")
    add_colmap_arguments(c)
    c.add_argument("--min-model-size", type=count_arg("--min-model-size", 1), default=None,
                   help="fewest registered images of a further model to keep (None: COLMAP's 10, at most 80%% of the images)")
    p.add_argument("--summary-json", default=None, metavar="FILE",
                   help="also write the summary as JSON (checked before any work; replaced whole, never in place)")
    p.add_argument("--overwrite", action="store_true",
                   help="rebuild everything in --out (else features.h5 / matches.h5 of the same configuration "
                        "are reused and an existing database.db or sparse/ is refused)")


def _check_summary_json(args: argparse.Namespace) -> None:
    """``--summary-json``, before any work: a writable file in an existing folder, and none of the inputs
    (an image of ``--images``, the image list, the pairs file) nor one of the other outputs in ``--out``."""
    target = Path(args.summary_json)
    check_output_file(target, "--summary-json")
    root, out = Path(args.images), Path(args.out)
    inputs = [Path(p) for p in (args.image_list, args.pairs) if p is not None and Path(p).is_file()]
    for p in inputs:
        if same_file(target, p):
            raise ValueError(f"--summary-json '{target}' is the input '{p}': refusing to overwrite an input")
    if root.is_dir():
        try:
            inside = Path(os.path.abspath(target)).relative_to(Path(os.path.abspath(root)))
        except ValueError:
            inside = None
        candidates = [root / inside] if inside is not None else []
        if target.exists():
            candidates = [p for p in root.rglob("*") if p.is_file()]
        for p in candidates:
            if p.exists() and same_file(target, p):
                raise ValueError(f"--summary-json '{target}' is the input image '{p}': refusing to overwrite "
                                 f"an input")
    for p in (out / "features.h5", out / "matches.h5", out / "database.db"):
        if same_file(target, p):
            raise ValueError(f"--summary-json '{target}' is the output '{p}': choose another file")


def run(args: argparse.Namespace) -> int:
    from ..frontend import resolve_device

    if args.device is not None:
        resolve_device(args.device)  # a ValueError naming the device, before any work
    if args.lines == "pytlsd":
        from ..lines.lsd import require_pytlsd

        try:
            require_pytlsd()
        except ImportError as exc:
            raise ValueError(f"--lines pytlsd: {exc}") from None
    if args.summary_json is not None:
        _check_summary_json(args)
    opts = dict(features=args.features, lines=args.lines, max_keypoints=args.max_keypoints,
                max_lines=args.max_lines, resize=args.resize or None, device=args.device)
    if args.superpoint_weights is not None:
        opts["superpoint_weights"] = args.superpoint_weights
    summary = reconstruct(args.images, args.out, pairs=args.pairs, image_list=args.image_list,
                          colmap=colmap_config(args), min_model_size=args.min_model_size,
                          overwrite=args.overwrite, verbose=args.verbose, num_workers=args.num_workers,
                          batch_size=args.batch_size, weights=args.weights, rotations=args.rotations, **opts)
    print(summary.table())
    if summary.failed:
        from .extract import failure_summary

        print(f"lightgluestick: warning: {failure_summary(summary.failed)}", file=sys.stderr)
    if args.summary_json is not None:
        write_atomically(args.summary_json, json.dumps(summary.to_dict(), indent=1))
    if summary.registered == 0:
        print("lightgluestick: error: COLMAP registered no image (no initial pair with enough verified matches); "
              "try more pairs (--pairs exhaustive), more keypoints, or --verbose for COLMAP's log", file=sys.stderr)
        return 1
    print(f"wrote {summary.out / 'sparse' / '0'} ({summary.registered} of {summary.images} images registered)")
    return 0


__all__ = ["add_arguments", "run"]
