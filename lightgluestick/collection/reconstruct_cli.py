"""``lightgluestick reconstruct``: extract, pairs, match-pairs, to-colmap and COLMAP's incremental mapping
of a small image collection (:func:`~lightgluestick.collection.colmap.reconstruct`). ``add_arguments`` /
``run`` for the CLI; the front-end defaults are read from :class:`~lightgluestick.frontend.FrontendConfig`."""

from __future__ import annotations

import argparse
import json
import sys

from ..argtypes import count_arg
from .colmap import reconstruct
from .to_colmap_cli import add_colmap_arguments, colmap_config


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..frontend import add_frontend_arguments

    p.add_argument("--images", required=True, metavar="DIR", help="images folder (names are paths relative to it)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder: features.h5, matches.h5, database.db, sparse/0/ (the largest model)")
    p.add_argument("--image-list", default=None, metavar="FILE",
                   help="file naming the images to use, one per line (None: every image file under DIR)")
    p.add_argument("--pairs", default="exhaustive", metavar="exhaustive|sequential:N|FILE",
                   help="which pairs to match: all, each image with its next N (sorted names), or a pairs file")
    g = p.add_argument_group("front-end (as in 'extract')")
    add_frontend_arguments(g, num_workers=True)
    m = p.add_argument_group("matching (as in 'match-pairs')")
    m.add_argument("--weights", default=None, help="matcher checkpoint: name or path (None: the shipped default)")
    m.add_argument("--batch-size", type=count_arg("--batch-size", 1), default=None,
                   help="pairs per durable write and, up to 2048 padded nodes on the CPU, per matcher call (None: 8)")
    c = p.add_argument_group("COLMAP")
    add_colmap_arguments(c)
    c.add_argument("--min-model-size", type=count_arg("--min-model-size", 1), default=None,
                   help="fewest registered images of a further model to keep (None: COLMAP's 10, at most 80%% of the images)")
    p.add_argument("--summary-json", default=None, metavar="FILE", help="also write the summary as JSON")
    p.add_argument("--overwrite", action="store_true",
                   help="rebuild everything in --out (else features.h5 / matches.h5 of the same configuration "
                        "are reused and an existing database.db or sparse/ is refused)")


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
    opts = dict(features=args.features, lines=args.lines, max_keypoints=args.max_keypoints,
                max_lines=args.max_lines, resize=args.resize or None, device=args.device)
    if args.superpoint_weights is not None:
        opts["superpoint_weights"] = args.superpoint_weights
    summary = reconstruct(args.images, args.out, pairs=args.pairs, image_list=args.image_list,
                          colmap=colmap_config(args), min_model_size=args.min_model_size,
                          overwrite=args.overwrite, verbose=args.verbose, num_workers=args.num_workers,
                          batch_size=args.batch_size, weights=args.weights, **opts)
    print(summary.table())
    if summary.failed:
        from .extract import failure_summary

        print(f"lightgluestick: warning: {failure_summary(summary.failed)}", file=sys.stderr)
    if args.summary_json is not None:
        with open(args.summary_json, "w") as fh:
            json.dump(summary.to_dict(), fh, indent=1)
    if summary.registered == 0:
        print("lightgluestick: error: COLMAP registered no image (no initial pair with enough verified matches); "
              "try more pairs (--pairs exhaustive), more keypoints, or --verbose for COLMAP's log", file=sys.stderr)
        return 1
    print(f"wrote {summary.out / 'sparse' / '0'} ({summary.registered} of {summary.images} images registered)")
    return 0


__all__ = ["add_arguments", "run"]
