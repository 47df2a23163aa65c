"""The official demo's command line: ``python -m lightgluestick.run -img1 A -img2 B``.

Matches two images with the official :class:`~lightgluestick.two_view_pipeline.TwoViewPipeline` conf,
writes the demo's four :data:`PICTURES` into ``--out`` (default: the current folder, as the official demo)
and shows them unless ``--skip-imshow``. The official flags, plus ours (``--features``, ``--weights``,
``--depth-confidence``, ``--out``, ``--device``: see ``--help``). Bad input (a missing or unreadable image,
a bad flag): one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from . import options
from .paths import DEMO_PAIR

__all__ = ["main", "build_conf", "run_demo"]

PICTURES = ("detected_lines.png", "detected_points.png", "line_matches.png", "point_matches.png")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit code 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_conf(max_pts: int = 1000, max_lines: int = 300, features: str = "aliked",
               superpoint_weights: str | None = None, weights: str | None = None,
               depth_confidence: float = -1) -> dict[str, Any]:
    """The official demo's TwoViewPipeline conf, with the point extractor and matcher weights chosen here."""
    points: dict[str, Any] = {"name": features, "trainable": False, "dense_outputs": True,
                              "max_num_keypoints": max_pts, "force_num_keypoints": False}
    if superpoint_weights is not None:
        points["weights"] = superpoint_weights
    matcher: dict[str, Any] = {"name": "lightgluestick", "depth_confidence": depth_confidence, "trainable": False}
    if weights is not None:
        matcher["weights"] = weights
    return {
        "name": "two_view_pipeline", "use_lines": True,
        "extractor": {
            "name": "wireframe", "point_extractor": points,
            "line_extractor": {"name": "lsd", "trainable": False, "max_num_lines": max_lines,
                               "force_num_lines": False, "min_length": 15},
            "wireframe_params": {"merge_points": True, "merge_line_endpoints": True, "nms_radius": 3},
        },
        "matcher": matcher, "ground_truth": {"from_pose_depth": False},
    }


def run_demo(img1: str, img2: str, conf: dict[str, Any], out: Path = Path("."), show: bool = False,
             device: str | None = None) -> dict[str, Any]:
    """The demo script: read both images as gray, match, draw the four pictures into ``out``; returns the numpy
    predictions (``batch_to_np`` of the pipeline output). ValueError: an image is missing or unreadable (named)."""
    import cv2
    import matplotlib.pyplot as plt
    import torch

    from . import viz2d
    from .two_view_pipeline import TwoViewPipeline
    from .utils import batch_to_np, numpy_image_to_torch

    grays = []
    for path in (img1, img2):
        if not os.path.isfile(path):
            raise ValueError(f"image not found: {path}")
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise ValueError(f"cannot read the image {path}")
        grays.append(gray)
    dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
    pipeline = TwoViewPipeline(conf).to(dev).eval()
    x = {f"view{i}": {"image": numpy_image_to_torch(g).to(dev)[None]} for i, g in enumerate(grays)}
    with torch.no_grad():
        pred = batch_to_np(pipeline(x))
    kp0, kp1, m0 = pred["keypoints0"], pred["keypoints1"], pred["matches0"]
    lines0, lines1, lm0 = pred["lines0"], pred["lines1"], pred["line_matches0"]
    matched_kps0, matched_kps1 = kp0[m0 != -1], kp1[m0[m0 != -1]]
    matched_lines0, matched_lines1 = lines0[lm0 != -1], lines1[lm0[lm0 != -1]]

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    img0, img1_ = cv2.cvtColor(grays[0], cv2.COLOR_GRAY2BGR), cv2.cvtColor(grays[1], cv2.COLOR_GRAY2BGR)
    drawings = [
        ("detected lines", lambda: viz2d.plot_lines([lines0, lines1], ps=4, lw=2)),
        ("detected points", lambda: viz2d.plot_keypoints([kp0, kp1], colors="c")),
        ("line matches", lambda: viz2d.plot_color_line_matches([matched_lines0, matched_lines1], lw=2)),
        ("point matches", lambda: viz2d.plot_matches(matched_kps0, matched_kps1, "green", lw=1, ps=0)),
    ]
    for (what, draw), name in zip(drawings, PICTURES, strict=True):
        viz2d.plot_images([img0, img1_], [f"Image 1 - {what}", f"Image 2 - {what}"], dpi=100)
        draw()
        viz2d.save_plot(out / name)  # atomic: a failed write keeps the previous picture
        if not show:
            plt.close(plt.gcf())
    if show:
        plt.show()
    return pred


def main(argv: list[str] | None = None) -> int:
    """Parse the official demo flags and run :func:`run_demo`; returns the exit code."""
    p = _Parser(prog="python -m lightgluestick.run", description="LightGlueStick demo (the official flags)")
    p.add_argument("-img1", default=str(DEMO_PAIR[0]), help="first image")
    p.add_argument("-img2", default=str(DEMO_PAIR[1]), help="second image")
    p.add_argument("--max_pts", type=int, default=1000, help="keypoints per image (-1: no limit)")
    p.add_argument("--max_lines", type=int, default=300, help="segments per image (-1: no limit)")
    p.add_argument("--skip-imshow", default=False, action="store_true", help="write the pictures, do not show them")
    p.add_argument("--features", default="aliked", choices=["aliked", "superpoint"], help="point features")
    options.add_superpoint_weights(p)
    p.add_argument("--weights", default=None, help="matcher checkpoint (default: the one for --features)")
    options.add_depth_confidence(p, default=-1)
    p.add_argument("--out", default=".", help="folder for the four pictures")
    options.add_device(p)
    args = p.parse_args(argv)
    conf = build_conf(args.max_pts, args.max_lines, args.features, args.superpoint_weights, args.weights,
                      args.depth_confidence)
    try:
        pred = run_demo(args.img1, args.img2, conf, Path(args.out), show=not args.skip_imshow, device=args.device)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"{p.prog}: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    n_points = int((pred["matches0"] != -1).sum())
    n_lines = int((pred["line_matches0"] != -1).sum())
    print(f"{n_points} point matches, {n_lines} line matches; pictures in {Path(args.out).resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
