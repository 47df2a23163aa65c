"""``lightgluestick to-colmap``: the keypoints and matches of ``extract`` / ``match-pairs`` into a COLMAP
database (:func:`~lightgluestick.collection.colmap.to_colmap`). ``add_arguments`` / ``run`` for the CLI."""

from __future__ import annotations

import argparse
import sys

from .colmap import CAMERA_MODES, ColmapConfig, to_colmap


def _number(name: str, kind: type, low: float):
    def parse(s: str):
        try:
            v = kind(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be {'an integer' if kind is int else 'a number'}, "
                                             f"got {s!r}") from None
        if not v >= low:
            raise argparse.ArgumentTypeError(f"{name} must be >= {low:g}, got {s}")
        return v
    return parse


def add_colmap_arguments(p: argparse.ArgumentParser) -> None:
    """The COLMAP options shared by ``to-colmap`` and ``reconstruct`` (defaults: :class:`ColmapConfig`)."""
    d = ColmapConfig()
    p.add_argument("--camera-model", default=d.camera_model,
                   help="COLMAP camera model (SIMPLE_RADIAL, PINHOLE, OPENCV, ...)")
    p.add_argument("--camera-mode", default=d.camera_mode, choices=list(CAMERA_MODES),
                   help="auto: one camera per image size and EXIF focal length; single: one for all; per_image")
    p.add_argument("--focal-factor", type=_number("--focal-factor", float, 1e-6), default=d.focal_factor,
                   help="focal length prior without EXIF, in units of the longer image side")
    p.add_argument("--min-matches", type=_number("--min-matches", int, 1), default=d.min_matches,
                   help="pairs with fewer point matches are not written")
    p.add_argument("--max-error", type=_number("--max-error", float, 1e-6), default=d.max_error,
                   help="RANSAC threshold of the two-view verification (px)")
    p.add_argument("--verify", action=argparse.BooleanOptionalAction, default=d.verify,
                   help="COLMAP's two-view geometric verification (the mapper uses verified matches only)")
    p.add_argument("--verbose", action="store_true", help="show COLMAP's log")


def colmap_config(args: argparse.Namespace) -> ColmapConfig:
    return ColmapConfig(camera_model=args.camera_model, camera_mode=args.camera_mode,
                        focal_factor=args.focal_factor, min_matches=args.min_matches, max_error=args.max_error,
                        verify=args.verify)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--features", required=True, metavar="FILE", help="features file written by 'extract'")
    p.add_argument("--matches", required=True, metavar="FILE", help="matches file written by 'match-pairs'")
    p.add_argument("--database", required=True, metavar="OUT.db", help="COLMAP database to write")
    p.add_argument("--images", default=None, metavar="DIR",
                   help="the images folder, for EXIF focal lengths (absent: the --focal-factor prior for all)")
    add_colmap_arguments(p)
    p.add_argument("--overwrite", action="store_true", help="replace an existing database")


def run(args: argparse.Namespace) -> int:
    report = to_colmap(args.features, args.matches, args.database, image_dir=args.images,
                       config=colmap_config(args), overwrite=args.overwrite, verbose=args.verbose)
    verified = f", {report.verified} verified" if report.verified is not None else " (not verified)"
    print(f"wrote {report.images} image(s), {report.cameras} camera(s), {report.keypoints} keypoints, "
          f"{report.pairs} pair(s) with {report.matches} point matches{verified} into {report.path} "
          f"in {report.seconds:.1f} s ({report.few_matches} pair(s) under --min-matches left out"
          f"{f', {len(report.dropped)} unusable pair(s) left out' if report.dropped else ''})")
    if report.dropped:
        print(f"lightgluestick: warning: {dropped_summary(report.dropped)}", file=sys.stderr)
    if report.failed:
        from .extract import failure_summary

        print(f"lightgluestick: warning: {failure_summary(report.failed)}", file=sys.stderr)
    return 0


def dropped_summary(dropped, limit: int = 3) -> str:
    """One line naming the first few pairs of the matches file that were left out, with their reasons."""
    items = list(dropped.items())
    shown = "; ".join(f"{group!r} ({why})" for group, why in items[:limit])
    more = f"; and {len(items) - limit} more" if len(items) > limit else ""
    return f"{len(items)} pair(s) of the matches file could not be used and were left out: {shown}{more}"


__all__ = ["dropped_summary", "add_arguments", "run", "add_colmap_arguments", "colmap_config"]
