"""Draw the rotation search on the demo pair: ``python tools/plot_rotation.py --out docs/rotation.png``.

Image 1 of :data:`lightgluestick.paths.DEMO_PAIR` is turned by 90 degrees clockwise (``np.rot90(image, 3)``)
and matched with ``rotations="all"``; the figure shows the homography inliers (green) and outliers (red)
drawn on image 1 **as given**, with the chosen turn in the title.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def main() -> int:
    import cv2
    import numpy as np

    from lightgluestick import Pipeline, viz
    from lightgluestick.paths import DEMO_PAIR

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="docs/rotation.png")
    p.add_argument("--max-keypoints", type=int, default=1024)
    p.add_argument("--resize", type=int, default=512, help="processing size (also the size drawn)")
    a = p.parse_args()
    pipe = Pipeline(max_keypoints=a.max_keypoints, resize=a.resize, device="cpu")
    im0 = np.ascontiguousarray(cv2.imread(str(DEMO_PAIR[0]))[:, :, ::-1])
    im1 = np.ascontiguousarray(np.rot90(cv2.imread(str(DEMO_PAIR[1]))[:, :, ::-1], 3))
    plain = pipe.match(im0, im1)
    r = pipe.match(im0, im1, rotations="all")
    _, info = r.estimate_homography(seed=0)
    _, info_plain = plain.estimate_homography(seed=0) if len(plain.point_matches) >= 4 else (None, {})
    pin, lin = info["point_inliers"], info["line_inliers"]
    k0, k1 = r._drawn(r.keypoints0, r.keypoints1)
    l0, l1 = r._drawn(r.lines0, r.lines1)
    n_plain = int(np.asarray(info_plain.get("point_inliers", np.zeros(0)), bool).sum())
    title = (f"image 1 turned 90 deg clockwise, drawn as given; rotations='all' chose rotation1 = {r.rotation1}\n"
             f"homography inliers {int(pin.sum())}/{len(r.point_matches)} points, {int(lin.sum())}/{len(r.line_matches)} "
             f"lines (without the search: {len(plain.point_matches)} point matches, {n_plain} inliers)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fig.png"
        viz.plot_inliers(r.images[0], r.images[1], k0, k1, r.point_matches, pin, l0, l1, r.line_matches, lin,
                         path, title=title)
        img = cv2.imread(str(path))
        scale = min(1.0, 1000 / img.shape[1])
        if scale < 1:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        from PIL import Image  # a 128-colour palette keeps the file small

        Image.fromarray(img[:, :, ::-1]).quantize(128).save(a.out, optimize=True)
    print(f"wrote {a.out}: rotation1 {r.rotation1}, {int(pin.sum())} point inliers; plain: {n_plain}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
