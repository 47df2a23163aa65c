"""The default resize keeps a 12 MP photo pair under 4 GB peak memory.

Run in a fresh interpreter so that the peak resident set (``ru_maxrss``) is this match's alone.
"""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from lightgluestick.paths import DEMO_PAIR

SCRIPT = r"""
import json, resource, sys
import numpy as np, torch
torch.set_num_threads(2)
from lightgluestick import Pipeline
H = np.array(json.loads(sys.argv[3]))
r = Pipeline(device="cpu").match(sys.argv[1], sys.argv[2])
p0 = r.keypoints0[r.point_matches[:, 0]].astype(np.float64)
p1 = r.keypoints1[r.point_matches[:, 1]].astype(np.float64)
q = np.c_[p0, np.ones(len(p0))] @ H.T
err = np.linalg.norm(q[:, :2] / q[:, 2:] - p1, axis=1)
print(json.dumps({"maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "sizes": r.image_sizes,
                  "matches": len(p0), "median_err": float(np.median(err)) if len(err) else None,
                  "within_8px": float((err < 8).mean()) if len(err) else 0.0}))
"""


@pytest.mark.slow
def test_a_4000x3000_jpeg_pair_matches_at_the_defaults_under_4_gb(tmp_path):
    base = cv2.imread(str(DEMO_PAIR[0]))
    big = cv2.resize(base, (4000, 3000), interpolation=cv2.INTER_CUBIC)
    # image 1: a known homography of image 0 in the 4000x3000 pixel frame (rotation, zoom, shift)
    a = np.deg2rad(6.0)
    H = np.array([[0.92 * np.cos(a), -0.92 * np.sin(a), 260.0], [0.92 * np.sin(a), 0.92 * np.cos(a), -90.0],
                  [1e-6, 0.0, 1.0]])
    warped = cv2.warpPerspective(big, H, (4000, 3000))
    p0, p1 = tmp_path / "a.jpg", tmp_path / "b.jpg"
    cv2.imwrite(str(p0), big, [cv2.IMWRITE_JPEG_QUALITY, 92])
    cv2.imwrite(str(p1), warped, [cv2.IMWRITE_JPEG_QUALITY, 92])
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(p0), str(p1), json.dumps(H.tolist())],
                         capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["sizes"] == [[4000, 3000], [4000, 3000]]  # reported in the original pixels
    assert res["matches"] > 200
    # coordinates in the original 4000x3000 frame: the matches follow H there
    assert res["median_err"] < 4.0 and res["within_8px"] > 0.9, res
    assert res["maxrss_kb"] < 4 * 1024 * 1024, f"peak RSS {res['maxrss_kb'] / 1024 ** 2:.2f} GiB"
