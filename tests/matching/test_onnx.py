"""ONNX export and the onnxruntime backend: parity with PyTorch on the demo pair, zero lines, errors.

One export per session (module fixture, into the cache folder of a temporary ``$LIGHTGLUESTICK_CACHE``),
shared by every test here, the CLI tests included (they find it in the cache).
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import sys

import pytest
import torch

pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from _models import active_line_path  # noqa: E402

from lightgluestick import cli  # noqa: E402
from lightgluestick.matching import LightGlueStick, save_checkpoint  # noqa: E402
from lightgluestick.matching.layers import filter_matches  # noqa: E402
from lightgluestick.matching.onnx import (  # noqa: E402
    OnnxMatcher,
    cached_export,
    default_cache_path,
    export_filter_matches,
    read_metadata,
)
from lightgluestick.paths import DEMO_PAIR  # noqa: E402
from lightgluestick.weights import DEFAULT_MATCHER  # noqa: E402
from lightgluestick_lab.bench.matcher import synthetic_wireframe_pair  # noqa: E402
from lightgluestick_lab.train.model import TrainableLightGlueStick  # noqa: E402

RESIZE = 480  # the demo pair downscaled (about 1000 nodes and 250 lines per image) to keep the tests quick


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    old = os.environ.get("LIGHTGLUESTICK_CACHE")
    d = tmp_path_factory.mktemp("lgs_cache")
    os.environ["LIGHTGLUESTICK_CACHE"] = str(d)
    yield d
    if old is None:
        os.environ.pop("LIGHTGLUESTICK_CACHE", None)
    else:
        os.environ["LIGHTGLUESTICK_CACHE"] = old


@pytest.fixture(scope="module")
def matcher():
    return LightGlueStick(weights=DEFAULT_MATCHER["aliked"], input_dim=128).eval()


@pytest.fixture(scope="module")
def onnx_file(cache_dir, matcher):
    """The default matcher exported once, where Pipeline(backend="onnxruntime") looks for it."""
    return cached_export(matcher, "aliked", weights=DEFAULT_MATCHER["aliked"])


@pytest.fixture(scope="module")
def onnx_matcher(onnx_file):
    return OnnxMatcher(onnx_file, features="aliked", input_dim=128)


@pytest.fixture(scope="module")
def demo_inputs():
    from lightgluestick import Pipeline
    from lightgluestick.types import pair_inputs

    pipe = Pipeline(device="cpu", resize=RESIZE)
    return pair_inputs(*[pipe.extract(str(p)) for p in DEMO_PAIR])


def _double(data):
    out = {}
    for k, v in data.items():
        if isinstance(v, torch.Tensor):
            out[k] = v.double() if v.is_floating_point() else v
        elif isinstance(v, dict):
            out[k] = {kk: vv.double() for kk, vv in v.items()}
        else:
            out[k] = v
    return out


def test_metadata_and_cache(onnx_file, matcher):
    meta = read_metadata(onnx_file)
    assert meta["features"] == "aliked" and meta["input_dim"] == "128" and meta["n_layers"] == "9"
    assert float(meta["filter_threshold"]) == matcher.conf.filter_threshold and meta["precision"] == "fp32"
    assert default_cache_path(matcher, "aliked") == onnx_file
    mtime = onnx_file.stat().st_mtime_ns
    assert cached_export(matcher, "aliked") == onnx_file and onnx_file.stat().st_mtime_ns == mtime  # a hit
    other = copy.deepcopy(matcher)
    with torch.no_grad():
        other.log_assignment[0].matchability.bias += 1
    assert default_cache_path(other, "aliked") != onnx_file  # other weights: another file


def test_parity_demo_pair(matcher, onnx_matcher, demo_inputs):
    """fp32 onnxruntime against PyTorch fp32 and the float64 model on the demo pair."""
    assert demo_inputs["keypoints0"].shape[1] > 700 and demo_inputs["lines_junc_idx0"].shape[1] > 100
    with torch.inference_mode():
        ref = matcher(demo_inputs)
        exact = copy.deepcopy(matcher).double()(_double(demo_inputs))
    out = onnx_matcher(demo_inputs)
    for key in ("log_assignment", "line_log_assignment"):
        a, b, c = ref[key], out[key], exact[key].float()
        # onnxruntime is as close to the float64 model as PyTorch fp32 is, in log values and in
        # probabilities: log values reach far below zero, where fp32 itself is off by about 1e-3, so a
        # fixed bound there would test fp32 rather than the export; the graph's log-sigmoid is the stable
        # form, not the exporter's Log(Sigmoid(x)), which loses those entries
        _close_as_fp32(a, b, c, key)
        assert (a.exp() - b.exp()).abs().max() < 3e-4, key
    for key in ("matches0", "matches1", "line_matches0", "line_matches1"):
        assert torch.equal(ref[key], out[key]), key
    assert int((out["matches0"] > -1).sum()) > 300 and int((out["line_matches0"] > -1).sum()) > 30
    for key in ("matching_scores0", "line_matching_scores0"):  # probabilities: the runtimes' 3e-4 bound
        assert (ref[key] - out[key]).abs().max() < 3e-4
    assert out["early_exit_layer_idx"] == 9


@pytest.mark.parametrize("th", [0.05, 0.3, 0.6])
def test_line_filter_threshold_parity(onnx_file, demo_inputs, th):
    """OnnxMatcher(line_filter_threshold=th) gives the PyTorch matcher's line matches at that threshold."""
    torch_matcher = LightGlueStick(weights=DEFAULT_MATCHER["aliked"], input_dim=128, line_filter_threshold=th).eval()
    om = OnnxMatcher(onnx_file, line_filter_threshold=th)
    assert om.line_filter_threshold == th and om.graph_line_filter_threshold == torch_matcher.conf.filter_threshold
    with torch.inference_mode():
        ref = torch_matcher(demo_inputs)
    out = om(demo_inputs)
    for key in ("line_matches0", "line_matches1", "matches0", "matches1"):
        assert torch.equal(ref[key], out[key]), key
    assert (ref["line_matching_scores0"] - out["line_matching_scores0"]).abs().max() < 1e-4
    assert int((out["line_matches0"] > -1).sum()) > 5
    with pytest.raises(ValueError, match=r"line_filter_threshold must be in \[0, 1\)"):
        OnnxMatcher(onnx_file, line_filter_threshold=1.5)


def test_line_filter_threshold_fixed_in_the_graph(trained, tmp_path):
    """'export onnx --line-filter-threshold 0.3' filters the graph's line matches at 0.3 and records it;
    the point threshold stays the checkpoint's."""
    weights = save_checkpoint(trained, tmp_path / "active.pth", half=False)
    out = tmp_path / "lines03.onnx"
    assert cli.main(["export", "onnx", str(out), "--weights", str(weights), "--layers", "2",
                     "--line-filter-threshold", "0.3"]) == 0
    meta = read_metadata(out)
    assert float(meta["line_filter_threshold"]) == 0.3
    assert float(meta["filter_threshold"]) == trained.conf.filter_threshold
    om = OnnxMatcher(out)
    assert om.line_filter_threshold == om.graph_line_filter_threshold == 0.3
    d = synthetic_wireframe_pair(150, 40, seed=3)
    with torch.inference_mode():
        ref = trained(d, return_all_layers=True)
    got = om(d)
    want = filter_matches(ref["all_line_log_assignment"][1], 0.3)
    assert torch.equal(got["line_matches0"], want[0]) and torch.equal(got["line_matches1"], want[1])
    assert cli.main(["export", "onnx", str(tmp_path / "x.onnx"), "--line-filter-threshold", "1.2"]) == 2


@pytest.fixture(scope="module")
def trained():
    """Weights whose ALMP is active (the default's ALMP update is zero), so the line graph counts
    (the lab's class, for the heads of every layer)."""
    model = TrainableLightGlueStick(features="aliked").eval()
    model.load_state_dict(active_line_path().state_dict())
    return model.eval()


@pytest.fixture(scope="module")
def onnx_2layers(tmp_path_factory):
    """'lightgluestick export onnx OUT --weights W --layers 2' (the CLI, once), W the active line path."""
    folder = tmp_path_factory.mktemp("onnx2")
    weights = save_checkpoint(active_line_path(), folder / "active.pth", half=False)
    out = folder / "m2.onnx"
    assert cli.main(["export", "onnx", str(out), "--weights", str(weights), "--layers", "2"]) == 0
    assert read_metadata(out)["n_layers"] == "2" and read_metadata(out)["weights"] == str(weights)
    return OnnxMatcher(out)


def _close_as_fp32(a, b, c, key):
    """``b`` (onnxruntime) is as close to ``c`` (float64) as ``a`` (PyTorch fp32) is, in log and probability."""
    assert a.shape == b.shape == c.shape, key
    assert (b - c).abs().max() <= 2 * (a - c).abs().max() + 1e-5, key
    # probabilities: the floor is the bound PyTorch and onnxruntime keep to each other (3e-4), since the
    # two runtimes' fp32 kernels sum in other orders on other CPU instruction sets (AVX2, AVX-512)
    assert (b.exp() - c.exp()).abs().max() <= max(3e-4, 2 * (a.exp() - c.exp()).abs().max()), key


@pytest.mark.parametrize("lines", [(0, 0), (0, 40), (40, 0), (1, 1), (40, 40)])
def test_zero_lines_and_other_sizes(trained, onnx_2layers, lines):
    """Numbers of nodes and lines the graph was not traced with, none in one or both images; the
    2-layer graph equals the head of layer 2 in PyTorch's training outputs."""
    d = synthetic_wireframe_pair(150, 40, seed=3)
    for i, L in enumerate(lines):
        d[f"lines_junc_idx{i}"] = d[f"lines_junc_idx{i}"][:, :L]
        d[f"lines{i}"] = d[f"lines{i}"][:, :L]
    with torch.inference_mode():
        ref = trained(d, return_all_layers=True)
        exact = copy.deepcopy(trained).double()(_double(d), return_all_layers=True)
    assert onnx_2layers.n_layers == 2
    out = onnx_2layers(d)
    assert out["line_log_assignment"].shape == (1, lines[0] + 1, lines[1] + 1)
    assert out["line_matches0"].shape == (1, lines[0]) and out["line_matches1"].shape == (1, lines[1])
    th = trained.conf.filter_threshold
    for key, all_key, names in (("log_assignment", "all_log_assignment", ("matches0", "matches1")),
                                ("line_log_assignment", "all_line_log_assignment", ("line_matches0", "line_matches1"))):
        a, c = ref[all_key][1], exact[all_key][1].float()
        _close_as_fp32(a, out[key], c, key)
        want = filter_matches(a, th)
        assert torch.equal(out[names[0]], want[0]) and torch.equal(out[names[1]], want[1]), key
    if min(lines) >= 40:  # the graph has real line matches to compare
        assert int((out["line_matches0"] > -1).sum()) > 5


def test_no_nodes_is_the_pytorch_empty_output(matcher, onnx_matcher):
    d = synthetic_wireframe_pair(20, 5, seed=1)
    d["keypoints1"] = d["keypoints1"][:, :0]
    d["descriptors1"] = d["descriptors1"][:, :0]
    d["lines_junc_idx1"] = d["lines_junc_idx1"][:, :0]
    d["lines1"] = d["lines1"][:, :0]
    with torch.inference_mode():
        ref = matcher(d)
    out = onnx_matcher(d)
    for key in ("log_assignment", "line_log_assignment", "matches0", "matches1", "line_matches0", "line_matches1"):
        assert torch.equal(ref[key], out[key]), key


@pytest.mark.parametrize("m,n", [(5, 7), (1, 1), (0, 4), (3, 0), (0, 0)])
def test_export_filter_matches_equals_filter_matches(m, n):
    g = torch.Generator().manual_seed(m * 10 + n)
    la = torch.randn(2, m + 1, n + 1, generator=g) * 3
    if m and n:  # a sure mutual match and a tie-free matrix
        la[:, 0, 0] = 100.0
    got = export_filter_matches(la, 0.1)
    want = filter_matches(la, 0.1)
    for a, b in zip(got, want, strict=True):
        assert a.shape == b.shape and torch.equal(a, b)
    if m and n:
        assert (got[0][:, 0] == 0).all()


def test_cli_match_onnxruntime_json(onnx_file, capsys):
    """'lightgluestick match IMG0 IMG1 --backend onnxruntime --json -' = the default backend's matches
    (no --onnx: Pipeline(backend="onnxruntime") finds the module's export in the cache)."""
    common = [str(DEMO_PAIR[0]), str(DEMO_PAIR[1]), "--json", "-", "--no-plots", "--resize", str(RESIZE),
              "--device", "cpu"]
    assert cli.main(["match", *common]) == 0
    ref = json.loads(capsys.readouterr().out)
    mtime = onnx_file.stat().st_mtime_ns
    assert cli.main(["match", *common, "--backend", "onnxruntime"]) == 0
    assert onnx_file.stat().st_mtime_ns == mtime and len(list(onnx_file.parent.iterdir())) == 1  # the cached file
    got = json.loads(capsys.readouterr().out)
    assert [m[:2] for m in got["point_matches"]] == [m[:2] for m in ref["point_matches"]]
    assert [m[:2] for m in got["line_matches"]] == [m[:2] for m in ref["line_matches"]]
    assert len(ref["point_matches"]) > 300 and len(ref["line_matches"]) > 30
    assert got["keypoints0"] == ref["keypoints0"] and got["early_exit_layer"] == 9


def test_errors(onnx_file, tmp_path, monkeypatch, capsys):
    from lightgluestick import Pipeline

    with pytest.raises(ValueError, match="features='aliked'"):
        OnnxMatcher(onnx_file, features="superpoint")
    with pytest.raises(ValueError, match="128-d"):
        OnnxMatcher(onnx_file, input_dim=256)
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a loadable ONNX model"):
        OnnxMatcher(bad)
    with pytest.raises(FileNotFoundError):
        OnnxMatcher(tmp_path / "missing.onnx")
    pipe = Pipeline(device="cpu", backend="onnxruntime", onnx_path=onnx_file)
    assert isinstance(pipe.matcher, OnnxMatcher) and pipe.matcher.path == onnx_file and pipe.backend == "onnxruntime"
    with pytest.raises(ValueError, match="unknown backend"):
        Pipeline(device="cpu", backend="tensorrt")
    with pytest.raises(ValueError, match="fixed depth"):
        Pipeline(device="cpu", backend="onnxruntime", onnx_path=onnx_file, depth_confidence=0.95)
    with pytest.raises(ValueError, match="filter_threshold"):
        Pipeline(device="cpu", backend="onnxruntime", onnx_path=onnx_file, filter_threshold=0.5)
    with pytest.raises(TypeError, match="fixes the matcher"):
        Pipeline(device="cpu", backend="onnxruntime", onnx_path=onnx_file, weights="aliked-lightglue")
    om = OnnxMatcher(onnx_file)
    d = synthetic_wireframe_pair(20, 5)
    with pytest.raises(ValueError, match="descriptor"):
        om({**d, "descriptors0": d["descriptors0"][..., :64]})
    # the CLI: one line, exit 2
    assert cli.main(["match", str(DEMO_PAIR[0]), str(DEMO_PAIR[1]), "--onnx", str(tmp_path / "missing.onnx"),
                     "--no-plots"]) == 2
    assert "--onnx" in capsys.readouterr().err
    assert cli.main(["export", "onnx", str(tmp_path / "x.onnx"), "--layers", "12"]) == 2
    err = capsys.readouterr().err
    assert "has 9 layers" in err and len(err.strip().splitlines()) == 1
    assert cli.main(["export", "onnx", str(tmp_path / "x.onnx"), "--precision", "fp16"]) == 2
    assert "invalid choice: 'fp16'" in capsys.readouterr().err
    # onnxruntime missing: the extra is named
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(ImportError, match=r"\.\[onnx\]"):
        OnnxMatcher(onnx_file)
    assert cli.main(["match", str(DEMO_PAIR[0]), str(DEMO_PAIR[1]), "--backend", "onnxruntime", "--no-plots"]) == 2
    assert '.[onnx]' in capsys.readouterr().err


def test_export_precision_choices_are_the_ones_that_export(capsys, tmp_path):
    """'export onnx --precision' offers fp32 only; fp16 and bf16 are refused by argparse, before any work."""
    import argparse

    from lightgluestick.matching.onnx import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    action = next(a for a in p._actions if a.dest == "precision")
    assert list(action.choices) == ["fp32"] and action.default == "fp32"
    for value in ("fp16", "bf16"):
        assert cli.main(["export", "onnx", str(tmp_path / "x.onnx"), "--precision", value]) == 2
        err = capsys.readouterr().err
        assert f"invalid choice: '{value}'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.onnx").exists()


def test_exported_file_mode_follows_the_umask(onnx_file):
    from lightgluestick.durable import umask_mode

    assert os.stat(onnx_file).st_mode & 0o777 == umask_mode()
# ==== the ONNX cache slot is checked before use ================================================================

def test_onnx_cache_slot_is_checked_before_use(tmp_path, monkeypatch):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from lightgluestick.matching.lightgluestick import LightGlueStick
    from lightgluestick.matching.onnx import cached_export, export_onnx, read_metadata

    monkeypatch.setenv("LIGHTGLUESTICK_CACHE", str(tmp_path / "cache"))
    torch.manual_seed(0)
    m = LightGlueStick(input_dim=128, descriptor_dim=64, n_layers=3, num_heads=2).eval()
    slot = cached_export(m, "aliked")
    assert read_metadata(slot)["n_layers"] == "3"
    export_onnx(m, tmp_path / "two.onnx", layers=2)  # another configuration copied into the slot
    shutil.copyfile(tmp_path / "two.onnx", slot)
    with pytest.warns(UserWarning, match="is not this matcher's export"):
        assert cached_export(m, "aliked") == slot
    assert read_metadata(slot)["n_layers"] == "3"
    slot.write_bytes(slot.read_bytes()[:500])  # a truncated file: a clear warning, exported again
    with pytest.warns(UserWarning, match="cannot be used"):
        cached_export(m, "aliked")
    assert read_metadata(slot)["n_layers"] == "3"
    assert cached_export(m, "aliked") == slot  # a good slot is used as it is


# ==== end of the ONNX cache-slot test ==========================================================================
