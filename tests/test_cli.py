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
    """Every command of the table is a parser of the tree; its --help exits 0 and shows a default when an
    option has one."""
    leaves = _leaf_commands()
    assert ["match"] in leaves and ["export", "onnx"] in leaves
    for words in leaves:
        with pytest.raises(SystemExit) as e:
            main([*words, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        assert e.value.code == 0, words
        assert out.startswith(f"usage: lightgluestick {' '.join(words)} "), (words, out[:80])
        shown = [a for a in _leaf_parser(words)._actions if a.option_strings and not a.required
                 and a.default not in (None, __import__("argparse").SUPPRESS) and a.help != __import__("argparse").SUPPRESS]
        assert "(default: " in out or not shown, words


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
# ==== output checks of `match` and `extract`: outputs never over inputs, refused before any work =======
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
    assert code == 2 and "--max-pairs must be a positive integer" in err

# ==== end of the output checks of `match` and `extract` ========================================================


def test_match_decodes_each_image_once(good, tmp_path, capsys, monkeypatch):
    """The early check reads headers only; the pipeline decodes each file once and the JSON names both sources."""
    import json

    import lightgluestick.io as lio

    other = tmp_path / "other.png"
    cv2.imwrite(str(other), (np.random.default_rng(1).random((64, 80)) * 255).astype(np.uint8))
    decoded = []
    real = lio.read_image_array

    def counting(path, *a, **k):
        decoded.append(str(path))
        return real(path, *a, **k)

    monkeypatch.setattr(lio, "read_image_array", counting)
    code = main(["match", good, str(other), "--json", "-", "--no-plots", "--device", "cpu", "--max-keypoints", "64"])
    out = capsys.readouterr().out
    assert code == 0 and sorted(decoded) == sorted([good, str(other)])
    doc = json.loads(out)
    assert (doc["image0"], doc["image1"]) == (good, str(other))


def test_damaged_image_body_exit_2_names_the_file(good, tmp_path, capsys):
    """A file whose header passes the early check but whose pixels do not decode: one line naming it."""
    bad = tmp_path / "cut.png"
    data = open(good, "rb").read()
    bad.write_bytes(data[:60])
    code, err = _run(["match", good, str(bad), "--no-plots", "--device", "cpu", "--max-keypoints", "64"], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and str(bad) in lines[0] and "Traceback" not in err


def test_help_states_each_default_once_and_none_for_required_options(capsys):
    """No option's help shows '(default:' twice, nor '(default: None)', and no required option shows a default."""
    import re

    for words in _leaf_commands():
        parser = _leaf_parser(words)
        with pytest.raises(SystemExit):
            main([*words, "--help"])
        out = capsys.readouterr().out
        entries = re.split(r"\n  (?=-)", out)  # one entry per option
        for entry in entries:
            flat = " ".join(entry.split())
            assert flat.count("(default:") <= 1, (words, flat)
            assert "(default: None)" not in flat, (words, flat)
        for action in parser._actions:
            if action.required and action.option_strings:
                entry = next(e for e in entries if e.lstrip().startswith(action.option_strings[0]))
                assert "(default:" not in entry, (words, entry)


def _leaf_parser(words):
    from lightgluestick.cli import build_parser

    parser = build_parser([*words])
    for w in words:
        sub = next(a for a in parser._actions if isinstance(a, __import__("argparse")._SubParsersAction))
        parser = sub.choices[w]
    return parser


@pytest.mark.parametrize("args,option,api", [
    (["match", "{good}", "{good}", "--features", "superpoint", "--no-plots", "--device", "cpu"],
     "--superpoint-weights PATH", "superpoint_weights"),
    (["extract", "--images", "{dir}", "--out", "{dir}/f.h5", "--features", "superpoint", "--device", "cpu"],
     "--superpoint-weights PATH", "superpoint_weights"),
    (["match", "{good}", "{good}", "--backend", "onnxruntime", "--depth-confidence", "0.9", "--no-plots",
      "--device", "cpu"], "--depth-confidence 0.9", "depth_confidence"),
])
def test_api_errors_name_the_option(good, tmp_path, capsys, args, option, api):
    """A ValueError of the API that reaches the CLI names the command's option, not the API field."""
    if "onnxruntime" in args:
        pytest.importorskip("onnxruntime")
    words = [a.format(good=good, dir=str(tmp_path)) for a in args]
    code, err = _run(words, capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and option in lines[0] and api not in lines[0], lines


def test_option_names_rewrites_api_fields_of_the_command_only():
    from lightgluestick.cli import _option_names, build_parser

    args = build_parser(["match", "a", "b"]).parse_args(["match", "a", "b"])
    assert _option_names("max_keypoints must be -1 (no limit), got -7", args) == "--max-keypoints must be -1 (no limit), got -7"
    assert _option_names("use backend='torch' or leave it unset", args) == "use --backend torch or leave it unset"
    assert _option_names("width_confidence=2 and max_lines=-9", args) == "--width-confidence 2 and --max-lines -9"
    kept = "pass resize=N (CLI --resize N); merge_radius=3 of FrontendConfig.max_pixels"
    assert _option_names(kept, args) == kept  # --resize already named; no such options in 'match'
    assert _option_names("max_keypoints=3", None) == "max_keypoints=3"


def test_full_disk_while_plotting_keeps_the_previous_png_and_names_it(good, tmp_path, capsys, monkeypatch):
    """A plot written on a full disk: exit 2, one line naming the PNG, the previous PNG whole, no temp file."""
    import errno

    from matplotlib.figure import Figure

    out = tmp_path / "plots"
    out.mkdir()
    previous = out / "lines.png"
    cv2.imwrite(str(previous), np.full((20, 30), 7, np.uint8))
    before = previous.read_bytes()

    def full_disk(self, fname, *a, **k):
        fname.write(b"\x89PNG\r\n\x1a\n partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", full_disk)
    code, err = _run(["match", good, good, "--out", str(out), "--device", "cpu", "--max-keypoints", "64"], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and f"cannot write '{previous}'" in lines[0], lines
    assert "No space left on device" in lines[0]
    assert previous.read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["lines.png"]


def test_plots_are_written_whole_with_the_umask_mode(good, tmp_path, capsys):
    from lightgluestick.durable import umask_mode

    out = tmp_path / "plots"
    assert main(["match", good, good, "--out", str(out), "--device", "cpu", "--max-keypoints", "64"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names and all(n.endswith(".png") for n in names), names
    for p in out.iterdir():
        assert p.read_bytes().startswith(b"\x89PNG") and p.stat().st_mode & 0o777 == umask_mode()
