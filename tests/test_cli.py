"""CLI: exit code 2 and one line on stderr for each bad input (no model is built for these)."""

import json
import subprocess
import sys

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from _cli_run import main_err, main_out_err, run_module  # noqa: E402  (after importorskip)

from lightgluestick.cli import DEMO_PAIR, main  # noqa: E402  (after importorskip)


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
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("lightgluestick: error:") and "Traceback" not in err
    assert str(bad) in lines[0] or kind == "onepixel" and "too small" in lines[0]


@pytest.mark.parametrize("args,needle", [
    (["match", "a.png"], "required"),
    (["match", "a.png", "b.png", "--max-keypoints", "-3"], "--max-keypoints"),
    (["match", "a.png", "b.png", "--max-lines", "many"], "--max-lines"),
    (["match", "a.png", "b.png", "--features", "sift"], "invalid choice"),
    (["match", "a.png", "b.png", "--depth-confidence", "2"], "--depth-confidence"),
    (["frobnicate"], "invalid choice"),
    (["eval"], "eval needs a task: homography, pose, suite"),
    (["train"], "train needs a step: export, fit"),
    (["train", "nonsense"], "invalid choice: 'nonsense' (choose from 'export', 'fit', 'export-trunk', 'candidate', 'sitting', 'calibrate')"),
    (["eval", "nonsense"], "invalid choice: 'nonsense' (choose from 'homography', 'pose', 'suite')"),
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


def test_lab_groups_without_the_lab_name_its_install(monkeypatch, capsys):
    """Without lightgluestick-lab, 'train' and 'eval' are one line naming the install, exit 2."""
    import lightgluestick.cli as cli

    monkeypatch.setattr(cli, "lab_commands", lambda: [])
    for group in ("train", "eval"):
        for words in ([group], [group, "fit", "--help"]):
            code, err = _run(words, capsys)
            lines = err.strip().splitlines()
            assert code == 2 and len(lines) == 1 and "pip install -e lab" in lines[0], (words, err)
    assert not any(g in ("train", "eval") for g, _, _, _ in cli.commands())


def _leaf_commands():
    from lightgluestick.cli import commands

    return [([name] if group is None else [group, name]) for group, name, _, _ in commands()]


def test_one_tree_every_subcommand_help_shows_defaults(capsys):
    """Every command of the table is a parser of the tree; its --help exits 0 and shows at least one default."""
    leaves = _leaf_commands()
    assert ["match"] in leaves and ["export", "onnx"] in leaves
    for words in leaves:
        with pytest.raises(SystemExit) as e:
            main([*words, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        assert e.value.code == 0, words
        assert out.startswith(f"usage: lightgluestick {' '.join(words)} "), (words, out[:80])
        assert "(default: " in out, words


@pytest.mark.parametrize("depth", [0, 1, 2])
def test_unknown_option_at_any_depth_exit_2_one_line(depth, capsys):
    leaves = _leaf_commands()
    groups = sorted({w[0] for w in leaves if len(w) == 2})
    cases = {0: [[]], 1: [[g] for g in groups] + [w for w in leaves if len(w) == 1],
             2: [w for w in leaves if len(w) == 2]}[depth]
    for words in cases:
        code, err = _run([*words, "--no-such-option"], capsys)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("lightgluestick: error:"), (words, err)
        # the unknown option is named, unless a missing required argument is reported first (match, extract)
        assert "unrecognized arguments: --no-such-option" in lines[0] or "are required" in lines[0], (words, err)
        if len(words) == 2:  # the message points at the command given, not the top level
            assert f"see 'lightgluestick {' '.join(words)} --help'" in lines[0], (words, err)


def test_plot_or_json_output_holding_another_kind_of_file_is_refused(good, tmp_path, capsys):
    out = tmp_path / "plots"
    out.mkdir()
    (out / "lines.png").write_bytes(b"\xff\xd8\xff\xe0 a jpeg")
    code, err = _run(["match", good, good, "--out", str(out)], capsys)
    assert code == 2 and "lines.png" in err and "is not a PNG image" in err
    doc = tmp_path / "notes.json"
    doc.write_text("my notes, not json")
    code, err = _run(["match", good, good, "--no-plots", "--json", str(doc)], capsys)
    assert code == 2 and "--json" in err and "is not a JSON file" in err and len(err.strip().splitlines()) == 1
    assert doc.read_text() == "my notes, not json"


def test_json_that_is_one_of_the_plots_is_refused(good, tmp_path, capsys):
    out = tmp_path / "D"
    code, err = _run(["match", good, good, "--out", str(out), "--json", str(out / "lines.png")], capsys)
    assert code == 2 and "--json" in err and "lines.png" in err and "overwrite each other" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_json_on_stdout_without_out_writes_no_plots(good, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(["match", good, good, "--json", "-", "--device", "cpu", "--max-keypoints", "64"])
    out = capsys.readouterr().out
    assert code == 0 and out.lstrip().startswith("{") and not (tmp_path / "lightgluestick_out").exists()
# ==== output checks of `match` and `extract`: outputs never over inputs, refused before any work ==============

@pytest.fixture
def no_pipeline(monkeypatch):
    """Any attempt to build a Pipeline fails the test: the check must come before any work."""
    import lightgluestick.pipeline as lp

    def refuse(*a, **k):
        raise AssertionError("a Pipeline was built before the output check")

    monkeypatch.setattr(lp, "Pipeline", refuse)


def test_json_onto_an_input_is_refused_and_the_input_kept(pair, capsys, no_pipeline):
    a, b = pair
    before = a.read_bytes()
    code, err = main_err(["match", a, b, "--json", a, "--no-plots"], capsys)
    assert code == 2 and "refusing to overwrite an input" in err and len(err.strip().splitlines()) == 1
    assert a.read_bytes() == before


def test_out_folder_holding_an_input_under_a_plot_name_is_refused(pair, tmp_path, capsys, no_pipeline):
    a, b = pair
    out = tmp_path / "out"
    out.mkdir()
    img = out / "point_matches.png"
    img.write_bytes(a.read_bytes())
    before = img.read_bytes()
    code, err = main_err(["match", img, b, "--out", out], capsys)
    assert code == 2 and "would overwrite the input image" in err
    assert img.read_bytes() == before


def test_out_is_a_file_and_unwritable_json_exit_2_before_work(pair, tmp_path, capsys, no_pipeline):
    a, b = pair
    f = tmp_path / "file.txt"
    f.write_text("x")
    code, err = main_err(["match", a, b, "--out", f], capsys)
    assert code == 2 and "is a file, not a folder" in err
    code, err = main_err(["match", a, b, "--json", tmp_path, "--no-plots"], capsys)
    assert code == 2 and "is a folder, not a file" in err
    code, err = main_err(["match", a, b, "--json", tmp_path / "nope" / "m.json", "--no-plots"], capsys)
    assert code == 2 and "folder does not exist" in err


def test_outputs_checked_before_any_work(tmp_path, capsys, monkeypatch):
    import lightgluestick.pipeline as lp

    def refuse(*a, **k):
        raise AssertionError("a Pipeline was built before the output check")

    monkeypatch.setattr(lp, "Pipeline", refuse)
    from lightgluestick.paths import DEMO_PAIR

    afile = tmp_path / "afile"
    afile.write_text("x")
    code, _, err = main_out_err(["match", DEMO_PAIR[0], DEMO_PAIR[1], "--out", afile / "sub"], capsys)
    assert code == 2 and "is a file, not a folder" in err, err
    code, _, err = main_out_err(["match", DEMO_PAIR[0], DEMO_PAIR[1], "--no-plots", "--json", afile / "m.json"], capsys)
    assert code == 2 and "is a file, not a folder" in err, err
    code, _, err = main_out_err(["extract", "--images", tmp_path, "--out", afile / "f.h5"], capsys)
    assert code == 2 and "is a file, not a folder" in err, err


def test_json_on_a_full_disk_keeps_the_previous_file(tmp_path):
    """--json is replaced whole, never cut short: on a full disk the previous file stays and no temporary is left."""
    from lightgluestick.paths import DEMO_PAIR

    target = tmp_path / "m.json"
    previous = json.dumps({"previous": list(range(3000))})  # a good JSON file, larger than the limit below
    target.write_text(previous)
    r = run_module(["match", DEMO_PAIR[0], DEMO_PAIR[1], "--json", target, "--no-plots", "--device", "cpu",
                    "--resize", "320", "--max-keypoints", "128", "--max-lines", "40"], limit_bytes=4096)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and str(target) in err[0] and "File too large" in err[0], err
    assert target.read_text() == previous
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]  # no temporary file left


def test_cli_minus_one_is_no_limit_and_bad_limits_exit_2(capsys, pair):
    code, err = main_err(["match", *pair, "--max-lines", "-2", "--no-plots"], capsys)
    assert code == 2 and "-1 (no limit), 0 (none)" in err
    code, err = main_err(["eval", "homography", "--dataset", "oxford_affine", "--max-pairs", "-3"], capsys)
    assert code == 2 and "max_pairs must be a positive integer" in err

# ==== end of the output checks of `match` and `extract` ========================================================
