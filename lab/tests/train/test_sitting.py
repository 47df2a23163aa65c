"""The timed sitting: the plan a budget buys, and ``train sitting`` ending in a candidate within its budget."""

from __future__ import annotations

import pytest
import torch
from _train_helpers import N_LAYERS

from lightgluestick.cli import main
from lightgluestick_lab.train import sitting as sitting_mod
from lightgluestick_lab.train.candidate import read_candidate
from lightgluestick_lab.train.sitting import plan_steps

pytestmark = pytest.mark.usefixtures("_one_thread")


def test_plan_scales_the_lr_shape_to_the_steps_the_budget_buys():
    p = plan_steps(630.0, 2.0, steps_per_epoch=100, reserve=30.0)  # (630 - 30) / 2 = 300 steps
    assert p == {"max_steps": 300, "epochs": 3, "lr_unit": "step", "lr_decay_start": 150, "lr_exp_div_10": 100.0}
    assert plan_steps(40.0, 3.0, steps_per_epoch=5, reserve=30.0)["max_steps"] == 3  # floor((40 - 30) / 3)
    assert plan_steps(33.0, 3.0, steps_per_epoch=5, reserve=30.0)["epochs"] == 1


@pytest.mark.parametrize("args, msg", [((20.0, 3.0, 5), "no time for a step"), ((100.0, 0.0, 5), "step_seconds"),
                                       ((float("nan"), 1.0, 5), "seconds"), ((100.0, 1.0, 0), "steps_per_epoch")])
def test_plan_refuses_what_buys_nothing(args, msg):
    with pytest.raises(ValueError, match=msg):
        plan_steps(*args, reserve=30.0)


def test_sitting_trains_the_planned_steps_and_writes_a_candidate(trunk_tiny, tmp_path, monkeypatch, capsys):
    """With a measured step of 10 s (the probe replaced) and 70 s, the plan is (70 - 30) / 10 = 4 steps: the
    run does them, the candidate holds the trained line path of the last layer and the plan."""
    monkeypatch.setattr(sitting_mod, "probe_step_seconds", lambda cfg, steps: (10.0, 3))
    monkeypatch.setattr(sitting_mod.time, "perf_counter", lambda: 0.0)  # no time passes outside the steps
    out = tmp_path / "cand.pth"
    over = [f"{k}={v}" for k, v in trunk_tiny["values"].items()
            if k not in ("patch_shape", "max_keypoints_range", "trunk_splits")]
    over += ["patch_shape=[160, 120]", "max_keypoints_range=[24, 64]", f"trunk_splits=[1, 2, {N_LAYERS}]",
             "line_path_layers=1", "lr=1e-3", f"output_dir={tmp_path / 'run'}", "save_every=0", "val_every=0"]
    assert main(["train", "sitting", "--recipe", "line_path_640", "--seconds", "70", "--out", str(out),
                 "--no-progress", *over]) == 0
    rec = read_candidate(out)
    assert rec["line_path_layers"] == 1 and rec["meta"]["step"] == 4
    assert rec["meta"]["sitting"]["planned_steps"] == 4 and rec["meta"]["recipe"]["max_steps"] == 4
    assert rec["meta"]["recipe"]["lr_decay_start"] == 2
    from lightgluestick_lab.train import build_model

    init = build_model(trunk_tiny["cfg"]).state_dict()
    changed = [n for n, t in rec["params"].items() if not torch.allclose(t.float(), init[n].half().float())]
    assert changed and all(n.startswith(f"transformers.{N_LAYERS - 1}.") or f"log_assignment.{N_LAYERS - 1}." in n
                           for n in changed)
    assert "4 of 4 planned steps" in capsys.readouterr().out


def test_sitting_refusals(trunk_tiny, tmp_path, capsys):
    assert main(["train", "sitting", "--recipe", "cpu", "--seconds", "60", "--out", str(tmp_path / "c.pth")]) == 2
    assert "line_path_layers" in capsys.readouterr().err
    assert main(["train", "sitting", "--seconds", "-1", "--out", str(tmp_path / "c.pth")]) == 2
    assert "--seconds" in capsys.readouterr().err
    assert main(["train", "sitting", "--seconds", "60", "--out", str(tmp_path)]) == 2
    assert "folder" in capsys.readouterr().err
    assert main(["train", "sitting", "--recipe", "line_path_640", "--seconds", "60", "--out", str(tmp_path / "c.pth"),
                 f"train_cache={tmp_path / 'none.h5'}", f"trunk_cache={tmp_path / 'none'}"]) == 2
    err = capsys.readouterr().err
    assert "missing training cache" in err and "--build" in err
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "last.pt").write_bytes(b"an earlier run")
    assert main(["train", "sitting", "--recipe", "line_path_640", "--seconds", "60", "--out", str(tmp_path / "c.pth"),
                 f"output_dir={tmp_path / 'old'}"]) == 2
    assert "holds a run already" in capsys.readouterr().err
    assert (tmp_path / "old" / "last.pt").read_bytes() == b"an earlier run"


def test_overrides_read_exponent_numbers_as_numbers():
    from lightgluestick_lab.train.config import parse_overrides

    assert parse_overrides(["lr=1e-3", "lr_warmup=20", "x=1.0e-4", "name=e5", "y=3e"]) == {
        "lr": 1e-3, "lr_warmup": 20, "x": 1e-4, "name": "e5", "y": "3e"}



def test_recipes_read_exponent_numbers_as_numbers(tmp_path):
    from lightgluestick_lab.train.config import load_config

    recipe = tmp_path / "r.yaml"
    recipe.write_text("base: line_path_640\nlr: 1e-3\n")
    assert load_config(str(recipe), []).lr == 1e-3


def test_sitting_build_makes_the_missing_caches_first(trunk_tiny, tmp_path, monkeypatch):
    """``--build`` exports the training pairs and their trunk states where they are missing, then trains from
    them; a second sitting over the same folders builds nothing (the files stay as they are)."""
    import json

    from lightgluestick_lab.train import CachedPairs

    monkeypatch.setattr(sitting_mod, "probe_step_seconds", lambda cfg, steps: (10.0, 3))
    monkeypatch.setattr(sitting_mod.time, "perf_counter", lambda: 0.0)
    v = dict(trunk_tiny["values"], train_cache=str(tmp_path / "train.h5"), trunk_cache=str(tmp_path / "trunk"))
    over = [f"{k}={v[k]}" for k in ("train_images", "train_cache", "trunk_cache", "init", "n_train_pairs",
                                    "max_keypoints", "max_lines", "batch_size", "epochs", "device")]
    over += ["patch_shape=[160, 120]", "max_keypoints_range=[24, 64]", f"trunk_splits=[1, 2, {N_LAYERS}]",
             "line_path_layers=2", "trunk_pairs=6", f"output_dir={tmp_path / 'run'}", "save_every=0"]
    args = ["train", "sitting", "--recipe", "line_path_640", "--seconds", "50", "--build", "--no-progress", *over]
    assert main(args + ["--out", str(tmp_path / "c.pth")]) == 0
    assert read_candidate(tmp_path / "c.pth")["meta"]["step"] == 2  # (50 - 30) / 10
    assert len(CachedPairs(tmp_path / "train.h5")) == 6
    conf = json.loads((tmp_path / "trunk" / "config.json").read_text())
    assert conf["n_pairs"] == 6 and conf["splits"] == [1, 2, N_LAYERS]
    stamps = {p: p.stat().st_mtime_ns for p in [tmp_path / "train.h5", *(tmp_path / "trunk").glob("part_*.h5")]}
    again = [a.replace(str(tmp_path / "run"), str(tmp_path / "run2")) for a in args]
    assert main(again + ["--out", str(tmp_path / "c2.pth")]) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
