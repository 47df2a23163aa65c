"""The threshold rule on a hand-made case, separate point / line thresholds in the matcher,
stored in and read from the checkpoint, and ``lightgluestick train calibrate`` end to end."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _train_helpers import _cfg

from lightgluestick.cli import main as cli_main
from lightgluestick.matching import LightGlueStick, save_checkpoint
from lightgluestick.matching.layers import filter_matches
from lightgluestick_lab.train.calibrate import (
    DEFAULT_GRID,
    calibrate_thresholds,
    precision_at,
    select_threshold,
    write_calibrated,
)

# 8 matches by descending score; correct: yes yes yes no yes no no no
SCORES = np.array([0.95, 0.85, 0.75, 0.65, 0.55, 0.45, 0.35, 0.25])
CORRECT = np.array([1, 1, 1, 0, 1, 0, 0, 0], dtype=bool)
GRID = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)

pytestmark = pytest.mark.usefixtures("_one_thread")


def test_precision_at_counts_strictly_above_the_threshold():
    assert precision_at(SCORES, CORRECT, 0.1) == (0.5, 8, 4)
    assert precision_at(SCORES, CORRECT, 0.55) == (0.75, 4, 3)  # 0.55 itself is out (strict, as the matcher)
    p, n, tp = precision_at(SCORES, CORRECT, 0.96)
    assert math.isnan(p) and n == 0 and tp == 0


# precision of "score > t" by hand: t = 0.1, 0.2: 4/8 = .5; 0.3: 4/7 = .571; 0.4: 4/6 = .667; 0.5: 4/5 = .8;
# 0.6: 3/4 = .75 (not monotone); 0.7, 0.8, 0.9: 3/3, 2/2, 1/1 = 1
@pytest.mark.parametrize("target, want", [
    (0.5, 0.1),    # every threshold qualifies: the smallest
    (0.6, 0.4),
    (0.75, 0.5),   # 0.6 (.75) qualifies too, but 0.5 is smaller
    (0.8, 0.5),
    (0.81, 0.7),
    (1.0, 0.7),
])
def test_select_threshold_smallest_that_reaches_the_target(target, want):
    r = select_threshold(SCORES, CORRECT, target, GRID)
    assert r["met"] and r["threshold"] == want and r["precision"] >= target
    p, n, _ = precision_at(SCORES, CORRECT, want)
    assert (r["precision"], r["matches"]) == (p, n)
    # no smaller grid threshold reaches the target
    assert all(not (precision_at(SCORES, CORRECT, t)[0] >= target) for t in GRID if t < want)


def test_select_threshold_unreachable_target_and_bad_input():
    wrong = np.zeros(8, dtype=bool)
    wrong[-1] = True  # the lowest score is the only correct one: precision falls as the threshold rises
    r = select_threshold(SCORES, wrong, 0.5, GRID)
    assert not r["met"] and r["threshold"] == 0.1 and r["precision"] == pytest.approx(1 / 8)
    r = select_threshold(SCORES[:0], CORRECT[:0], 0.5, GRID)
    assert not r["met"] and r["matches"] == 0
    with pytest.raises(ValueError, match="target"):
        select_threshold(SCORES, CORRECT, 1.5, GRID)
    with pytest.raises(ValueError, match="grid"):
        select_threshold(SCORES, CORRECT, 0.5, (0.5, 1.2))
    with pytest.raises(ValueError, match="shape"):
        precision_at(SCORES, CORRECT[:3], 0.5)
    assert DEFAULT_GRID[0] == 0.05 and DEFAULT_GRID[-1] == 0.95 and len(DEFAULT_GRID) == 19


def _inputs(seed=0, n=12, L=5):
    g = torch.Generator().manual_seed(seed)
    data = {}
    for i in (0, 1):
        data[f"keypoints{i}"] = torch.rand(1, n, 2, generator=g) * 100
        data[f"descriptors{i}"] = torch.randn(1, n, 32, generator=g)
        data[f"lines_junc_idx{i}"] = torch.stack([torch.arange(L), torch.arange(L) + L], -1)[None]
        data[f"view{i}"] = {"image_size": torch.tensor([[100.0, 100.0]])}
    return data


def test_line_threshold_is_separate_and_defaults_to_the_point_threshold():
    torch.manual_seed(0)
    base = LightGlueStick(input_dim=32, descriptor_dim=32, n_layers=2, num_heads=2, filter_threshold=0.0).eval()
    data = _inputs()
    with torch.no_grad():
        a = base(data)
        lth = float(a["line_log_assignment"][0, :-1, :-1].exp().max())  # above every line score: no line match
        base.conf.line_filter_threshold = lth
        b = base(data)
    assert (a["line_matches0"] > -1).sum() > 0 and (b["line_matches0"] == -1).all()
    assert torch.equal(a["matches0"], b["matches0"])  # the points keep their threshold
    want = filter_matches(a["line_log_assignment"], lth)[0]
    assert torch.equal(b["line_matches0"], want)
    assert LightGlueStick(input_dim=32, descriptor_dim=32, n_layers=1, num_heads=2).conf.line_filter_threshold is None


def test_stored_line_threshold_is_read_and_an_argument_overrides_it(tmp_path):
    from lightgluestick import Frontend, Pipeline

    m = LightGlueStick.from_pretrained("aliked")
    m.conf.filter_threshold, m.conf.line_filter_threshold = 0.25, 0.6
    path = save_checkpoint(m, tmp_path / "cal.pth")
    got = LightGlueStick(weights=path)
    assert got.conf.filter_threshold == pytest.approx(0.25) and got.conf.line_filter_threshold == pytest.approx(0.6)
    over = LightGlueStick(weights=path, line_filter_threshold=0.3)
    assert over.conf.line_filter_threshold == pytest.approx(0.3) and over.conf.filter_threshold == pytest.approx(0.25)
    fe = Frontend(max_keypoints=64, device="cpu")
    pipe = Pipeline(fe, weights=str(path))
    assert pipe.matcher.conf.line_filter_threshold == pytest.approx(0.6)
    pipe = Pipeline(fe, weights=str(path), line_filter_threshold=0.45)
    assert pipe.matcher.conf.line_filter_threshold == pytest.approx(0.45)
    # a file without the entry: lines use the point threshold
    assert LightGlueStick(weights="aliked-lightglue-endpoints").conf.line_filter_threshold is None


def test_write_calibrated_keeps_the_weights_and_the_meta(tmp_path):
    src = save_checkpoint(LightGlueStick.from_pretrained("aliked"), tmp_path / "w.pth", meta={"origin": "test"})
    out = write_calibrated(src, tmp_path / "w_cal.pth", 0.35, 0.55, meta={"calibration": {"pairs": 3}})
    a, b = torch.load(src, weights_only=True), torch.load(out, weights_only=True)
    assert b["config"]["filter_threshold"] == pytest.approx(0.35) and b["config"]["line_filter_threshold"] == pytest.approx(0.55)
    assert b["meta"]["origin"] == "test" and b["meta"]["calibration"] == {"pairs": 3} and b["meta"]["storage"] == "float16"
    assert all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in a["state_dict"])
    with pytest.raises(ValueError, match="input weights"):
        write_calibrated(src, src, 0.3, 0.3)
    with pytest.raises(ValueError, match="line_threshold"):
        write_calibrated(src, tmp_path / "x.pth", 0.3, 1.0)


def test_write_calibrated_stores_the_radius_to_run_at(tmp_path):
    """Weights trained at 4 px (their recipe says so) calibrated with merge_radius=3: the file's front-end
    entry says 3, and Pipeline(weights=...) builds its wireframes at 3; without the argument the recipe's
    4 stays the default; an explicit Pipeline merge_radius still wins; a bad radius names itself."""
    from lightgluestick import Pipeline

    src = save_checkpoint(LightGlueStick.from_pretrained("aliked"), tmp_path / "w.pth",
                          meta={"recipe": {"merge_radius": 4.0, "max_keypoints": 512}})
    at3 = write_calibrated(src, tmp_path / "at3.pth", 0.2, 0.2, merge_radius=3.0)
    kept = write_calibrated(src, tmp_path / "kept.pth", 0.2, 0.2)
    assert torch.load(at3, weights_only=True)["meta"]["frontend"] == {"merge_radius": 3.0}
    assert torch.load(at3, weights_only=True)["meta"]["recipe"]["merge_radius"] == 4.0  # the training record stays
    assert LightGlueStick(weights=at3).trained_frontend == {"merge_radius": 3.0}
    assert LightGlueStick(weights=kept).trained_frontend == {"merge_radius": 4.0}
    kw = dict(max_keypoints=64, device="cpu")
    assert Pipeline(weights=str(at3), **kw).merge_radius == 3.0
    assert Pipeline(weights=str(kept), **kw).merge_radius == 4.0
    assert Pipeline(weights=str(at3), merge_radius=2.5, **kw).merge_radius == 2.5
    for bad in (0, -1.0, float("nan"), True, "3"):
        with pytest.raises(ValueError, match="merge_radius"):
            write_calibrated(src, tmp_path / "bad.pth", 0.2, 0.2, merge_radius=bad)
    assert not (tmp_path / "bad.pth").exists()


def test_calibrating_the_initialisation_against_itself(tiny, tmp_path, capsys):
    """The bar is the reference's own precision at 0.1, so calibrating that same network picks 0.1 or a
    smaller grid value, and meets the bar."""
    from lightgluestick_lab.train.dataset import CachedPairs

    ds = CachedPairs(tiny["cfg"].train_cache)
    init = LightGlueStick(weights="aliked-lightglue-endpoints")
    res = calibrate_thresholds(init, ds, init=init, grid=(0.05, 0.1, 0.2, 0.5), progress=False)
    assert init.conf.filter_threshold == 0.1 and init.conf.line_filter_threshold is None  # restored after the passes
    for kind in ("point", "line"):
        assert res["init"][kind]["threshold"] == 0.1 and res["init"][kind]["matches"] > 0
        assert res[kind]["met"] and res[kind]["threshold"] <= 0.1
        assert res[kind]["precision"] >= res["init"][kind]["precision"]
    out = tmp_path / "cal.pth"
    rc = cli_main(["train", "calibrate", "--weights", "aliked-lightglue-endpoints", "--cache", tiny["cfg"].train_cache, "--out", str(out),
                         "--grid", "0.05,0.1,0.2,0.5", "--no-progress", "--max-pairs", "2"])
    text = capsys.readouterr().out
    assert rc == 0 and "| point |" in text and "| line |" in text
    m = LightGlueStick(weights=out)
    stored = torch.load(out, weights_only=True)["meta"]["calibration"]
    assert m.conf.filter_threshold == stored["point"]["threshold"] and m.conf.line_filter_threshold == stored["line"]["threshold"]
    assert torch.load(out, weights_only=True)["meta"]["calibration"]["pairs"] == 2
    # by default the file runs at the front-end's radius (the reference's inference 3 px), said in the output
    from lightgluestick.frontend import FrontendConfig

    assert m.trained_frontend == {"merge_radius": FrontendConfig().merge_radius}
    assert f"merge radius {FrontendConfig().merge_radius:g} px" in text
    out2 = tmp_path / "cal_trained.pth"
    assert cli_main(["train", "calibrate", "--weights", "aliked-lightglue-endpoints", "--cache", tiny["cfg"].train_cache,
                     "--out", str(out2), "--grid", "0.1", "--no-progress", "--max-pairs", "1",
                     "--merge-radius", "trained"]) == 0
    assert "frontend" not in torch.load(out2, weights_only=True)["meta"]  # the init records no radius: none written


def test_calibrate_cli_bad_input_exit_2(tmp_path, capsys):
    assert cli_main(["train", "calibrate", "--weights", "aliked-lightglue-endpoints", "--cache", str(tmp_path / "nope.h5")]) == 2
    assert "not found" in capsys.readouterr().err
    assert cli_main(["train", "calibrate", "--weights", "aliked-lightglue-endpoints", "--cache", "x.h5", "--grid", "a:b"]) == 2
    assert "--grid" in capsys.readouterr().err
    assert cli_main(["train", "calibrate", "--cache", "x.h5"]) == 2
    assert "--weights" in capsys.readouterr().err
    for bad in ("0", "-2", "wide", "nan"):
        assert cli_main(["train", "calibrate", "--weights", "aliked-lightglue-endpoints", "--cache", "x.h5",
                         "--merge-radius", bad]) == 2
        err = capsys.readouterr().err
        assert "--merge-radius" in err and len(err.strip().splitlines()) == 1


def test_a_training_checkpoint_is_calibrated_as_its_model(tiny, tmp_path, capsys):
    """train calibrate --weights last.pt: the run's model (as best_weights.pth would hold it, fp16),
    calibrated and written with the step in its meta; the training checkpoint is left unchanged."""
    from lightgluestick_lab.train.checkpoint import weights_from_train_checkpoint
    from lightgluestick_lab.train.loop import Trainer

    tr = Trainer(_cfg(tiny, tmp_path, max_steps=2, val_every=0, save_every=2, tensorboard=False, progress=False))
    tr.fit()
    last = tmp_path / "run" / "last.pt"
    before = last.read_bytes()
    w = weights_from_train_checkpoint(last, tmp_path / "w.pth")
    rec = torch.load(w, weights_only=True)
    assert rec["meta"]["step"] == 2 and rec["meta"]["train_checkpoint"] == "last.pt"
    assert ("val" in rec["meta"]) == (tr.best["step"] == 2)  # the validation numbers of that very step, if any
    want = {k: v.detach().half().float() for k, v in tr.model.named_parameters()}  # (buffers follow the config)
    got = dict(LightGlueStick(weights=w).named_parameters())
    assert set(got) == set(want) and all(torch.equal(got[k].float(), want[k]) for k in want)
    out = tmp_path / "cal.pth"
    rc = cli_main(["train", "calibrate", "--weights", str(last), "--cache", tiny["cfg"].val_cache, "--out", str(out),
                   "--grid", "0.1,0.5", "--no-progress"])
    assert rc == 0 and "training checkpoint (step 2)" in capsys.readouterr().out
    cal = dict(LightGlueStick(weights=out).named_parameters())
    assert all(torch.equal(cal[k].float(), want[k]) for k in want)
    assert torch.load(out, weights_only=True)["meta"]["step"] == 2 and last.read_bytes() == before
