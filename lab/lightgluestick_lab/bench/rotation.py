"""``python -m lightgluestick_lab.bench rotation``: cost and choice rule of the rotation search.

Timing mode (default): on the demo pair with image 1 turned by 90 degrees, the wall clock of one plain
match (``rotations=None``), of ``rotations=[0]`` (one pass through the search's code: must cost the same
and give the same matches) and of the four-turn search ``rotations="all"`` (interleaved, ``--repeats``
rounds, medians), and the ratio search / plain. The header names torch's CPU capability and the load
average.

``--choice``: the confusion table (correct turn x chosen turn) of every rule, on real pairs of the suite
(``oxford_affine`` pairs 1-N for N in ``--oxford``, default 1-3, ``line_matching_benchmark`` pairs with a
homography, the first ``--evd`` pairs of ``evd``), image 1 turned by 0, 90, 180 and 270 degrees, and each of those with an extra
interpolated in-plane turn of +-30 degrees about the centre (canvas grown to hold the whole image). The
rules: ``matches``, ``confidence``, ``homography`` and ``fundamental`` inliers on a full match of each turn
(:func:`lightgluestick.rotation.turn_score`), and ``two-stage:<rule>``, the same ranked on a match of the
:data:`~lightgluestick.rotation.SEARCH_KEYPOINTS` strongest keypoints per image (what
:meth:`lightgluestick.Pipeline.match` runs). The pass bar is read on the turned pairs whose upright match
has at least 20 correct point matches (reprojection error under 3 px with the ground-truth homography):
at least 98 % chosen right, and no such upright pair moved away from 0. For the turned pairs chosen right,
the ratio of their correct point matches and of their precision to the upright pair's is printed.

An exact quarter turn of an image is the same image as another turn of it, so each pair's 12 turned
images (3 in-plane offsets x 4 quarter turns) are extracted and matched once each, and every (given turn,
tried turn) case reads the match of the image it produces.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from lightgluestick import options

TURNS = (0, 90, 180, 270)
OFFSETS = (0, 30, -30)
FULL_RULES = ("matches", "confidence", "homography", "fundamental")
TWO_STAGE_RULES = ("two-stage:confidence", "two-stage:matches", "two-stage:homography")
MIN_CORRECT = 20
#: a case whose two best turns leave in-plane rotations within this many degrees of each other accepts both
AMBIGUOUS_DEG = 10.0
PX = 3.0


def _load() -> str:
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except (AttributeError, OSError):
        return "n/a"


def _header(threads: int) -> str:
    return (f"torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}, "
            f"{threads} thread(s), load average {_load()}")


# ----------------------------------------------------------------------------- timing
def timing(repeats: int = 2, max_keypoints: int = 1024, max_lines: int = 250, threads: int = 1) -> dict[str, Any]:
    """Median seconds of a plain match, of ``rotations=[0]`` and of the four-turn search (demo pair,
    image 1 turned by 90 degrees), interleaved ``repeats`` times after a warm-up."""
    import cv2

    from lightgluestick import Pipeline
    from lightgluestick.paths import DEMO_PAIR

    torch.set_num_threads(threads)
    pipe = Pipeline(max_keypoints=max_keypoints, max_lines=max_lines, device="cpu")
    im0 = np.ascontiguousarray(cv2.imread(str(DEMO_PAIR[0]))[:, :, ::-1])
    im1 = np.ascontiguousarray(np.rot90(cv2.imread(str(DEMO_PAIR[1]))[:, :, ::-1], 1))
    runs = {"plain": {}, "rotations=[0]": {"rotations": [0]}, "rotations=all": {"rotations": "all"}}
    pipe.match(im0, im1)  # warm-up
    times: dict[str, list] = {k: [] for k in runs}
    results = {}
    for _ in range(repeats):
        for name, kw in runs.items():
            t = time.perf_counter()
            results[name] = pipe.match(im0, im1, **kw)
            times[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    same = (np.array_equal(results["plain"].point_matches, results["rotations=[0]"].point_matches)
            and np.array_equal(results["plain"].keypoints1, results["rotations=[0]"].keypoints1))
    return {"median_s": med, "ratio": med["rotations=all"] / med["plain"], "ratio0": med["rotations=[0]"] / med["plain"],
            "same_as_plain": same, "results": results, "header": _header(threads),
            "settings": f"max_keypoints {max_keypoints}, max_lines {max_lines}, resize {pipe.resize}, {repeats} rounds"}


def format_timing(t: dict[str, Any]) -> str:
    r = t["results"]
    lines = [t["header"], f"demo pair, image 1 turned by 90 degrees; {t['settings']}", "",
             f"{'run':<16}{'median s':>10}{'x plain':>9}{'points':>8}{'lines':>7}{'rotation1':>11}"]
    for k, s in t["median_s"].items():
        lines.append(f"{k:<16}{s:>10.2f}{s / t['median_s']['plain']:>9.2f}{len(r[k].point_matches):>8}"
                     f"{len(r[k].line_matches):>7}{r[k].rotation1:>11}")
    stages = r["rotations=all"].timings_ms
    lines += ["", "four-turn search, last round, ms: " + ", ".join(f"{k} {v:.0f}" for k, v in stages.items()),
              f"search / plain: {t['ratio']:.2f}x (goal <= 2.5x); rotations=[0] / plain: {t['ratio0']:.2f}x, "
              f"same matches as plain: {t['same_as_plain']}"]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- choice
def pairs_for_choice(evd_count: int = 2, limit: int | None = None, oxford: Sequence[int] = (3,)) -> list:
    """The real pairs of ``--choice`` (each with a homography): ``oxford_affine`` pairs 1-N for N in
    ``oxford``, every ``line_matching_benchmark`` pair with a homography, the first ``evd_count`` of ``evd``."""
    from lightgluestick_lab.eval import datasets as ds

    out = []
    for p in ds.oxford_affine():
        if p.meta["index"][1] in tuple(oxford):
            out.append(("oxford_affine", p))
    for p in ds.line_matching_benchmark(detector="ed"):
        if p.H_0to1 is not None:
            out.append(("line_matching_benchmark", p))
    for p in ds.evd()[:evd_count]:
        out.append(("evd", p))
    return out[:limit] if limit else out


def _read(path) -> np.ndarray:
    from lightgluestick.io import load_image

    t, _ = load_image(path)
    a = (t.clamp(0, 1) * 255).round().to(torch.uint8).numpy()
    return a[0] if a.shape[0] == 1 else np.ascontiguousarray(a.transpose(1, 2, 0))


def in_plane_map(size: tuple[int, int], degrees: float) -> tuple[np.ndarray, tuple[int, int]]:
    """The 3x3 map of an image of ``size (W, H)`` turned by ``degrees`` counter-clockwise about its centre
    onto a canvas grown to hold it all, and that canvas's ``(W, H)`` (pixel centres at integers)."""
    import cv2

    w, h = size
    if degrees == 0:
        return np.eye(3), (w, h)
    M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), degrees, 1.0)
    c, s = abs(M[0, 0]), abs(M[0, 1])
    nw, nh = int(np.ceil(w * c + h * s)), int(np.ceil(w * s + h * c))
    M[0, 2] += (nw - 1) / 2 - (w - 1) / 2
    M[1, 2] += (nh - 1) / 2 - (h - 1) / 2
    return np.vstack([M, [0, 0, 1]]), (nw, nh)


def in_plane(image: np.ndarray, degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """``image`` turned by ``degrees`` counter-clockwise about its centre (bilinear, canvas grown to hold
    it all) and the 3x3 map of its pixels into the new image (pixel centres at integers)."""
    import cv2

    if degrees == 0:
        return image, np.eye(3)
    H, (nw, nh) = in_plane_map((image.shape[1], image.shape[0]), degrees)
    return cv2.warpAffine(image, H[:2], (nw, nh), flags=cv2.INTER_LINEAR, borderValue=0), H


def residual_degrees(H_0to1: np.ndarray, size0: tuple[int, int], size1: tuple[int, int], offset: float,
                     turn: int) -> float:
    """The in-plane rotation (degrees, in (-180, 180]) left between image 0 and image 1 turned by ``offset``
    (interpolated) then by the quarter turn ``turn``: the angle of the ground truth's local map at the
    centre of image 0. The right turn of a case is the one that leaves the smallest."""
    from lightgluestick.rotation import turn_points

    Hb, size_b = in_plane_map(size1, offset)
    H = Hb @ H_0to1
    c = np.array([[(size0[0] - 1) / 2, (size0[1] - 1) / 2]])
    pts = np.concatenate([c, c + [[1.0, 0.0]], c + [[0.0, 1.0]]])
    q = turn_points(_apply(H, pts), turn, size_b)
    J = np.stack([q[1] - q[0], q[2] - q[0]], 1)  # columns: d/dx, d/dy
    return float(np.degrees(np.arctan2(J[1, 0] - J[0, 1], J[0, 0] + J[1, 1])))


def add_residuals(measured: Sequence[dict[str, Any]], pairs: Sequence | None = None) -> None:
    """Fill ``residual`` (:func:`residual_degrees`) in every cell of ``measured`` that lacks it (pairs
    found again by dataset and name when not given)."""
    from lightgluestick.io import image_size_from_header

    if pairs is None:
        pairs = [p for _, p in pairs_for_choice(10 ** 6, None, range(2, 7))]
    by_name = {p.name: p for p in pairs}
    for m in measured:
        if all("residual" in m[f"{o}/{t}"] for o in OFFSETS for t in TURNS):
            continue
        p = by_name[m["name"]]
        s0, s1 = (tuple(image_size_from_header(x)) for x in (p.image0_path, p.image1_path))
        for off in OFFSETS:
            for t in TURNS:
                m[f"{off}/{t}"]["residual"] = residual_degrees(p.H_0to1, s0, s1, off, t)


def _apply(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.concatenate([xy, np.ones((len(xy), 1))], 1) @ H.T
    return p[:, :2] / p[:, 2:]


def _figures(pipe, wf0, wf1, keypoints) -> dict[str, Any]:
    """Matches of ``wf0`` / ``wf1`` (optionally cut to ``keypoints``) in the original pixels of each."""
    from lightgluestick.pipeline import _matches_from_output, strongest_keypoints

    a, b = strongest_keypoints(wf0, keypoints), strongest_keypoints(wf1, keypoints)
    out = pipe.match_wireframes(a, b)
    pm, ps = _matches_from_output(out["matches0"][0], out["matching_scores0"][0])
    lm, ls = _matches_from_output(out["line_matches0"][0], out["line_matching_scores0"][0])
    n0, s0 = pipe.frontend.to_original(a)
    n1, s1 = pipe.frontend.to_original(b)
    n0, n1, s0, s1 = (x.cpu().numpy().astype(np.float64) for x in (n0, n1, s0, s1))
    return {"p0": n0[pm[:, 0]], "p1": n1[pm[:, 1]], "ps": ps, "ls": ls,
            "l0": s0.reshape(-1, 2, 2)[lm[:, 0]], "l1": s1.reshape(-1, 2, 2)[lm[:, 1]]}


def measure_pair(pipe, pair) -> dict[str, Any]:
    """Every rule's score of every (offset, orientation) image of one pair, and the correct point matches
    of each orientation's full match."""
    from lightgluestick import rotation as rot

    fe = pipe.frontend
    im0, im1 = (_read(p) for p in (pair.image0_path, pair.image1_path))
    small0, scale0 = fe.prepare(torch.from_numpy(_chw(im0)))
    wf0 = fe.extract_processed(small0, scale0, (im0.shape[1], im0.shape[0]))
    rows: dict[str, Any] = {"name": pair.name}
    for off in OFFSETS:
        base, Hb = in_plane(im1, off)
        size_b = (base.shape[1], base.shape[0])
        small, scale = fe.prepare(torch.from_numpy(_chw(base)))
        H = Hb @ pair.H_0to1  # image 0 -> the offset image
        for o in TURNS:
            turned_scale = (scale[1], scale[0]) if (o // 90) % 2 else scale
            wf1 = fe.extract_processed(rot.turn_image(small, o), turned_scale, rot.turned_size(size_b, o))
            cell = {}
            for stage, kp in (("full", None), ("few", rot.SEARCH_KEYPOINTS)):
                f = _figures(pipe, wf0, wf1, kp)
                rules = FULL_RULES if stage == "full" else ("confidence", "matches", "homography")
                cell[stage] = {r: rot.turn_score(r, f["p0"], f["p1"], f["ps"], f["ls"], f["l0"], f["l1"]) for r in rules}
                if stage == "full":  # correct point matches, in the offset image's pixels as given
                    p1 = rot.unturn_points(f["p1"], o, size_b)
                    err = np.linalg.norm(_apply(H, f["p0"]) - p1, axis=1) if len(p1) else np.zeros(0)
                    cell["correct"] = int((err < PX).sum())
                    cell["matches"] = int(len(p1))
            cell["residual"] = residual_degrees(pair.H_0to1, (im0.shape[1], im0.shape[0]),
                                                (im1.shape[1], im1.shape[0]), off, o)
            rows[f"{off}/{o}"] = cell
    return rows


def _chw(a: np.ndarray) -> np.ndarray:
    a = a.astype(np.float32) / 255.0
    return a[None] if a.ndim == 2 else np.ascontiguousarray(a.transpose(2, 0, 1))


def _score(cell: dict[str, Any], rule: str) -> float:
    if rule.startswith("two-stage:"):
        return cell["few"][rule.split(":", 1)[1]]
    return cell["full"][rule]


def _rules(measured: Sequence[dict[str, Any]]) -> tuple[str, ...]:
    """The rules every cell of ``measured`` has a score of (a file saved before a rule was added lacks it)."""
    cells = [m[f"{o}/{t}"] for m in measured for o in OFFSETS for t in TURNS]
    return tuple(r for r in FULL_RULES + TWO_STAGE_RULES
                 if all((r.split(":", 1)[1] in c["few"]) if r.startswith("two-stage:") else (r in c["full"]) for c in cells))


def evaluate(measured: Sequence[dict[str, Any]], rules: Sequence[str]) -> dict[str, Any]:
    """Confusion tables and pass figures of every rule over every (pair, offset, given turn) case."""
    from lightgluestick import rotation as rot

    out = {}
    for rule in rules:
        conf = np.zeros((4, 4), int)  # right rotation1 x chosen rotation1, eligible cases
        tally = {"turned": [0, 0], "upright": [0, 0], "offset": [0, 0], "all_turned": [0, 0], "ambiguous": [0, 0],
                 "offset_matchable": [0, 0]}
        ratios: dict[str, tuple[list, list]] = {"turned": ([], []), "offset": ([], [])}
        for m in measured:
            up = m["0/0"]
            eligible = up["correct"] >= MIN_CORRECT
            for off in OFFSETS:
                res = {o: abs(m[f"{off}/{o}"]["residual"]) for o in TURNS}
                best_o = min(TURNS, key=res.__getitem__)
                fine = {o for o in TURNS if res[o] <= res[best_o] + AMBIGUOUS_DEG}  # near 45: either of two
                for a in TURNS:  # image 1 given turned by a: trying turn t reads orientation a + t
                    right = (best_o - a) % 360
                    chosen = rot.choose((t, _score(m[f"{off}/{(a + t) % 360}"], rule)) for t in TURNS)
                    ok = (a + chosen) % 360 in fine
                    if len(fine) > 1:
                        tally["ambiguous"][1] += 1
                    kind = "upright" if (off == 0 and a == 0) else ("turned" if off == 0 else "offset")
                    if eligible:
                        tally[kind][0] += ok
                        tally[kind][1] += 1
                        if kind != "upright":
                            tally["all_turned"][0] += ok
                            tally["all_turned"][1] += 1
                        if kind == "offset" and m[f"{off}/{best_o}"]["correct"] >= MIN_CORRECT:
                            tally["offset_matchable"][0] += ok
                            tally["offset_matchable"][1] += 1
                        conf[TURNS.index(right), TURNS.index(chosen)] += 1
                        if ok and kind != "upright":
                            c = m[f"{off}/{(a + chosen) % 360}"]
                            ratios[kind][0].append(c["correct"] / up["correct"])
                            prec = c["correct"] / max(c["matches"], 1)
                            ratios[kind][1].append(prec / (up["correct"] / max(up["matches"], 1)))
        out[rule] = {"confusion": conf, "tally": tally, "ratios": ratios}
    return out


def format_choice(ev: dict[str, Any], measured: Sequence[dict[str, Any]], header: str) -> str:
    n_el = sum(m["0/0"]["correct"] >= MIN_CORRECT for m in measured)
    lines = [header, f"{len(measured)} pairs, {n_el} with >= {MIN_CORRECT} correct upright point matches "
             f"(the eligible pairs: {n_el} x 12 cases each: 3 offsets (0, +30, -30 degrees) x 4 given turns)", ""]
    for rule, e in ev.items():
        def pct(k, t=e["tally"]):
            a, b = t[k]
            return f"{a}/{b} ({100 * a / b:.1f} %)" if b else "-"

        lines.append(f"rule {rule}: quarter-turned {pct('turned')}, +-30 {pct('offset')} (of which matchable at the "
                     f"right turn {pct('offset_matchable')}), all turned {pct('all_turned')}, upright kept {pct('upright')}")
        lines.append("  right\\chosen " + "".join(f"{a:>6}" for a in TURNS))
        for i, a in enumerate(TURNS):
            lines.append(f"  {a:>12} " + "".join(f"{v:>6}" for v in e["confusion"][i]))
        for kind, what in (("turned", "quarter-turned"), ("offset", "+-30")):
            rc, rp = e["ratios"][kind]
            if not rc:
                continue
            lines.append(f"  {what}, chosen right: correct-match ratio to upright min {min(rc):.2f}, median "
                         f"{np.median(rc):.2f} ({sum(r >= 0.8 for r in rc)}/{len(rc)} >= 0.8); precision ratio min "
                         f"{min(rp):.2f}, median {np.median(rp):.2f} ({sum(r >= 0.95 for r in rp)}/{len(rp)} >= 0.95)")
        lines.append("")
    return "\n".join(lines)


def choice(evd_count: int = 2, limit: int | None = None, max_keypoints: int = 512, max_lines: int = 128,
           resize: int = 480, threads: int = 1, save: str | None = None,
           oxford: Sequence[int] = (3,)) -> tuple[str, dict[str, Any]]:
    from tqdm import tqdm

    from lightgluestick import Pipeline
    from lightgluestick.rotation import SEARCH_KEYPOINTS

    torch.set_num_threads(threads)
    pipe = Pipeline(max_keypoints=max_keypoints, max_lines=max_lines, resize=resize, device="cpu")
    header = (_header(threads) + f"; max_keypoints {max_keypoints}, max_lines {max_lines}, resize {resize}, "
              f"search keypoints {SEARCH_KEYPOINTS}")
    measured = []
    for ds_name, pair in tqdm(pairs_for_choice(evd_count, limit, oxford), desc="rotation --choice", file=sys.stderr):
        row = measure_pair(pipe, pair)
        row["dataset"] = ds_name
        measured.append(row)
        if save:
            with open(save, "w") as f:
                json.dump(measured, f)
    ev = evaluate(measured, FULL_RULES + TWO_STAGE_RULES)
    return format_choice(ev, measured, header), ev


def _or(value: Any, default: int) -> Any:
    """An option's value, or the mode's ``default`` when it was not given (-1 stays None: no limit)."""
    return value if options.given(value) else default


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lightgluestick_lab.bench rotation", description=__doc__.split("\n")[0])
    p.add_argument("--choice", action="store_true", help="confusion table per rule on real turned pairs")
    p.add_argument("--repeats", type=int, default=2, help="timing: interleaved rounds")
    options.add_max_keypoints(p, options.PIPELINE_DEFAULT)  # not given: 1024 (timing), 512 (--choice)
    options.add_max_lines(p, options.PIPELINE_DEFAULT)  # not given: 250 (timing), 128 (--choice)
    options.add_resize(p, 480)  # --choice: longer side of the processed images
    p.add_argument("--evd", type=int, default=2, help="--choice: how many evd pairs")
    p.add_argument("--oxford", default="3", help="--choice: oxford_affine pairs 1-N for these N (comma-separated)")
    p.add_argument("--limit", type=int, default=None, help="--choice: at most this many pairs")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--save", default=None, metavar="FILE", help="--choice: per-pair figures as JSON (written as it goes)")
    p.add_argument("--from-json", default=None, metavar="FILE", help="--choice: tables of a --save file, no matching")
    a = p.parse_args(list(argv) if argv is not None else None)
    if a.repeats < 1 or a.threads < 1:
        p.error("--repeats and --threads must be >= 1")
    if a.choice:
        if a.from_json:
            with open(a.from_json) as f:
                measured = json.load(f)
            add_residuals(measured)
            print(format_choice(evaluate(measured, _rules(measured)), measured, f"from {a.from_json}"))
            return 0
        text, _ = choice(a.evd, a.limit, _or(a.max_keypoints, 512), _or(a.max_lines, 128), a.resize, a.threads, a.save,
                         [int(v) for v in a.oxford.split(",") if v])
        print(text)
        return 0
    print(format_timing(timing(a.repeats, _or(a.max_keypoints, 1024), _or(a.max_lines, 250), a.threads)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
