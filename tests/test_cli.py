"""CLI: exit code 2 and one line on stderr for each bad input (no model is built for these)."""

import json
import subprocess
import sys

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from lightgluestick.cli import DEMO_PAIR, main


def _run(args, capsys):
    code = main(args)
    err = capsys.readouterr().err
    return code, err


@pytest.fixture
def good(tmp_path):
    p = tmp_path / "good.png"
    cv2.imwrite(str(p), (np.random.default_rng(0).random((64, 64)) * 255).astype(np.uint8))
    return str(p)


@pytest.mark.parametrize("kind", ["missing", "dir", "empty", "text", "onepixel"])
def test_bad_images_exit_2_one_line(tmp_path, good, kind, capsys):
    bad = tmp_path / f"bad_{kind}.png"
    if kind == "dir":
        bad = tmp_path
    elif kind == "empty":
        bad.write_bytes(b"")
    elif kind == "text":
        bad.write_text("not an image")
    elif kind == "onepixel":
        cv2.imwrite(str(bad), np.zeros((1, 1), np.uint8))
    code, err = _run(["match", good, str(bad), "--no-plots"], capsys)
    assert code == 2
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("lightgluestick: error:") and "Traceback" not in err
    assert str(bad) in lines[0] or kind == "onepixel" and "too small" in lines[0]


@pytest.mark.parametrize("args,needle", [
    (["match", "a.png"], "required"),
    (["match", "a.png", "b.png", "--max-keypoints", "-3"], "--max-keypoints"),
    (["match", "a.png", "b.png", "--max-lines", "many"], "--max-lines"),
    (["match", "a.png", "b.png", "--features", "sift"], "invalid choice"),
    (["match", "a.png", "b.png", "--depth-confidence", "2"], "--depth-confidence"),
    (["frobnicate"], "invalid choice"),
    (["eval"], "eval needs a task"),
    (["train", "nonsense"], "train needs a step"),
])
def test_usage_errors(args, needle, capsys):
    code, err = _run(args, capsys)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_bad_device(good, capsys):
    code, err = _run(["match", good, good, "--device", "cuda:7" if not __import__("torch").cuda.is_available() else "nonsense"], capsys)
    assert code == 2 and "--device" in err or "device" in err


def test_json_folder_missing(good, tmp_path, capsys):
    code, err = _run(["match", good, good, "--json", str(tmp_path / "no" / "such" / "x.json")], capsys)
    assert code == 2 and "does not exist" in err


def test_demo_pair_ships():
    assert all(p.is_file() for p in DEMO_PAIR)


def test_licences_command(capsys):
    code = main(["licences"])
    out = capsys.readouterr().out
    assert code == 0 and "| weights |" in out and "aliked-n16" in out


def test_module_entry_point():
    r = subprocess.run([sys.executable, "-m", "lightgluestick", "match"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr


def test_version_and_help_show_the_config_defaults(capsys):
    from lightgluestick import __version__
    from lightgluestick.frontend import FrontendConfig

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and __version__ in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["match", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    d = FrontendConfig()
    assert f"(default: {d.max_keypoints})" in text and f"(default: {d.max_lines})" in text
    assert f"(default: {d.features})" in text and "-1 no limit, 0 none" in text


def test_eval_and_train_help_list_their_tasks(capsys):
    for cmd, words in (("eval", ("homography", "pose", "suite")), ("train", ("export", "fit"))):
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        out = capsys.readouterr().out
        assert e.value.code == 0 and all(w in out for w in words) and "unrecognized" not in out
