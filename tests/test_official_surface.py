"""Code written for the official LightGlueStick package runs unchanged on ours: the official import path,
conf dict, attributes, outputs, weights lookup, TwoViewPipeline, utils, viz2d and the demo command line."""

from __future__ import annotations

import importlib.metadata
import shutil
import socket
import time
from pathlib import Path

import pytest
import torch

import lightgluestick
from lightgluestick.lightgluestick import LightGlueStick
from lightgluestick.matching.official import OFFICIAL_CONF, OFFICIAL_DEFAULT_CONF

CASES = ["small", "medium", "realistic", "early_exit", "no_early_exit_same_input", "pruning", "pruning_early_exit",
         "junction_hub", "one_line", "one_line_vs_many", "empty0"]
INDEX_KEYS = ("matches0", "matches1", "line_matches0", "line_matches1", "prune0", "prune1")
#: every key the official forward returns (the early return of an image without nodes: the first row only)
EMPTY_KEYS = {"matches0", "matches1", "matching_scores0", "matching_scores1", "log_assignment", "line_log_assignment",
              "line_matches0", "line_matches1", "line_matching_scores0", "line_matching_scores1"}
OFFICIAL_KEYS = EMPTY_KEYS | {"prune0", "prune1", "early_exit_layer_idx", "raw_line_scores"}


@pytest.fixture(scope="module")
def parity_dir(fixtures_dir):
    d = fixtures_dir / "lightgluestick_parity"
    if not (d / "weights.pt").is_file():
        pytest.skip(f"parity fixtures not found in {d}")
    return d


@pytest.fixture(scope="module")
def weights(parity_dir) -> str:
    return str(parity_dir / "weights.pt")


_CASES = {}


def _case(parity_dir, name):
    if name not in _CASES:
        _CASES[name] = torch.load(parity_dir / f"case_{name}.pt", map_location="cpu", weights_only=False)
    return _CASES[name]


def _cast(x, dtype):
    if isinstance(x, dict):
        return {k: _cast(v, dtype) for k, v in x.items()}
    return x.to(dtype) if torch.is_tensor(x) and x.is_floating_point() else x


@pytest.fixture(scope="module")
def net(weights):
    return LightGlueStick({"weights": weights}).eval()


# ----------------------------------------------------------------------------- the conf-dict door

def test_one_class_behind_every_import_path():
    import lightgluestick.matching as matching

    assert LightGlueStick is lightgluestick.LightGlueStick is matching.LightGlueStick


@pytest.mark.parametrize("name", CASES)
def test_parity_through_the_conf_door_fp64(parity_dir, name):
    """Each fixture case's own merged official conf, as the official class got it: float64, exact indices."""
    case = _case(parity_dir, name)
    conf = {**case["config"], "weights": str(parity_dir / "weights.pt")}
    model = LightGlueStick(conf).double()
    assert model.conf.depth_confidence == conf["depth_confidence"]
    assert model.conf["width_confidence"] == conf["width_confidence"]
    assert dict(model.conf) == conf  # every official key, merged over the defaults
    inputs = _cast(case["input"], torch.float64)
    with torch.no_grad():
        out = model(inputs)
    ref = case["output_fp64"]
    assert set(ref) <= set(out)
    for key, v in ref.items():
        if key == "early_exit_layer_idx":
            assert out[key] == v
        elif key in INDEX_KEYS:
            assert out[key].shape == v.shape and torch.equal(out[key].to(v.dtype), v), key
        else:
            assert out[key].shape == v.shape, key
            if v.numel():
                assert (out[key] - v.double()).abs().max().item() < 1e-4, key


def test_merged_conf_and_attributes(net, weights):
    assert LightGlueStick.default_conf == OFFICIAL_DEFAULT_CONF
    assert set(OFFICIAL_DEFAULT_CONF) == {"name", "input_dim", "add_scale_ori", "descriptor_dim", "n_layers", "num_heads",
                                          "flash", "depth_confidence", "width_confidence", "filter_threshold",
                                          "weights", "max_num_lines"}
    assert list(net.conf.keys()) == list(OFFICIAL_CONF)
    assert net.conf.max_num_lines == 600 and net.conf.loss["fn"] == "nll" and net.conf.weights == weights
    assert net.conf.name == "lightgluestick" and net.conf.trainable is True and net.conf.flash is True
    assert net.url.endswith("/lightgluestick.tar") and net.url.startswith("https://")
    assert {"keypoints0", "descriptors1", "lines_junc_idx0", "view1"} <= set(net.required_data_keys)
    # the existing attribute uses keep working: dataclass fields, writable, not the official extras when saved
    import dataclasses

    assert "max_num_lines" not in dataclasses.asdict(net.conf) and dataclasses.asdict(net.conf)["almp"] == "sparse"
    m = LightGlueStick({"weights": weights, "depth_confidence": 0.5, "max_num_lines": 700, "trainable": False})
    assert m.conf.depth_confidence == 0.5 and m.eye_mask.shape == (1, 1400, 1400)
    assert not any(p.requires_grad for p in m.parameters())
    m.conf.depth_confidence = -1
    assert m.conf["depth_confidence"] == -1


@pytest.mark.parametrize("conf,needle", [
    ({"depth_confidense": 0.9}, "depth_confidence"),       # misspelt: named, with the suggestion and the keys
    ({"with_confidence": 0.9}, "width_confidence"),
    ({"loss": {"gama": 2.0}}, "gamma"),
    ({"add_scale_ori": True}, "add_scale_ori"),
    ({"n_layers": 0}, "n_layers"),
])
def test_bad_conf_keys_are_refused_naming_them(conf, needle, weights):
    with pytest.raises(ValueError, match=needle) as e:
        LightGlueStick({"weights": weights, **conf})
    if "unknown" in str(e.value):
        assert "valid keys" in str(e.value) and f"did you mean {needle!r}" in str(e.value)
        assert ("filter_threshold" if "loss" not in conf else "nll_balancing") in str(e.value)


def test_conf_dict_and_keywords_together_is_a_type_error(weights):
    with pytest.raises(TypeError, match="not both"):
        LightGlueStick({"weights": weights}, depth_confidence=0.5)
    with pytest.raises(TypeError):
        LightGlueStick({"weights": weights, "flash": "yes"})


def test_our_weights_through_the_conf_door():
    """A registry name: the checkpoint's own sizes (128-d ALIKED) when the conf does not give them."""
    m = LightGlueStick({"weights": "aliked-lightglue-endpoints"})
    k = LightGlueStick(features="aliked")
    assert m.conf.input_dim == 128
    sd_m, sd_k = m.state_dict(), k.state_dict()
    assert all(torch.equal(sd_m[key], sd_k[key]) for key in sd_k)


# ----------------------------------------------------------------------------- eye_mask and outputs

def test_eye_mask_is_a_buffer_like_identity(net):
    m = LightGlueStick({"weights": net.conf.weights})
    eye = m.eye_mask
    assert eye.shape == (1, 1200, 1200) and torch.equal(eye[0], torch.eye(1200))
    assert "eye_mask" not in m.state_dict()
    m.double()
    assert m.eye_mask.dtype == torch.float64  # moved and cast with the module, as buffers are
    m.float()
    m.eye_mask = torch.eye(2000)[None]
    assert m.eye_mask.shape == (1, 2000, 2000)
    with pytest.raises(ValueError, match=r"\[1, n, n\]"):
        LightGlueStick({"weights": net.conf.weights}).eye_mask = torch.eye(3)


def test_limap_steps_line_by_line(parity_dir, weights):
    """LIMAP's LightGlueStick matcher code, step by step (device = CPU here)."""
    case = _case(parity_dir, "medium")
    ckpt = Path(weights)

    class options:
        depth_confidence = -1

    device = "cpu"
    net = LightGlueStick({"weights": str(ckpt), "depth_confidence": options.depth_confidence})
    net = net.eval().to(device)
    net.eye_mask = net.eye_mask.to(device)
    inputs = {k: v for k, v in case["input"].items()}
    n = int(inputs["lines_junc_idx0"].max()) + 1 + 2000  # a large wireframe: a bigger identity
    if net.eye_mask.shape[-1] < n:
        net.eye_mask = torch.eye(n, device=net.eye_mask.device)[None]
    with torch.no_grad():
        out = net(inputs)
    ref = case["output"]
    assert out["matches0"].shape == ref["matches0"].shape
    assert out["matching_scores0"].dtype == torch.float32
    assert out["line_matches0"].shape == ref["line_matches0"].shape
    scores = out["raw_line_scores"][0]
    assert scores.shape == (inputs["lines0"].shape[1], inputs["lines1"].shape[1])
    with torch.no_grad():
        again = LightGlueStick({"weights": str(ckpt)}).eval()(inputs)  # the bigger eye_mask changed nothing
    for key in ("matches0", "line_matches0", "raw_line_scores", "log_assignment"):
        assert torch.equal(out[key], again[key]), key


def test_official_output_keys_shapes_dtypes(parity_dir, net):
    for name in ("small", "pruning", "empty0"):
        case = _case(parity_dir, name)
        model = LightGlueStick({**case["config"], "weights": net.conf.weights})
        with torch.no_grad():
            out = model(case["input"])
        ref = case["output"]
        assert set(ref) <= set(out)
        assert set(ref) == (EMPTY_KEYS if name == "empty0" else OFFICIAL_KEYS)
        for key, v in ref.items():
            if torch.is_tensor(v):
                assert out[key].shape == v.shape and out[key].dtype == v.dtype, (name, key)
            else:
                assert type(out[key]) is type(v), (name, key)


def test_no_lines_gives_every_official_key(parity_dir, net):
    """The official code crashes without lines; here every key is there with consistent shapes."""
    inp = dict(_case(parity_dir, "small")["input"])
    for i in (0, 1):
        inp[f"lines{i}"] = inp[f"lines{i}"][:, :0]
        inp[f"lines_junc_idx{i}"] = inp[f"lines_junc_idx{i}"][:, :0]
        inp[f"line_scores{i}"] = inp[f"line_scores{i}"][:, :0]
    with torch.no_grad():
        out = net(inp)
    assert OFFICIAL_KEYS <= set(out)
    assert out["line_matches0"].shape == (1, 0) and out["raw_line_scores"].shape == (1, 0, 0)
    assert out["line_log_assignment"].shape == (1, 1, 1)


def test_missing_input_key_names_it(parity_dir, net):
    inp = dict(_case(parity_dir, "small")["input"])
    del inp["descriptors1"]
    with pytest.raises(ValueError, match="descriptors1"):
        net(inp)


# ----------------------------------------------------------------------------- the official weights lookup

def test_weights_none_reads_the_release_from_torch_hub(tmp_path, monkeypatch, weights, parity_dir):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    folder = Path(torch.hub.get_dir()) / "checkpoints"
    folder.mkdir(parents=True)
    shutil.copy(weights, folder / "lightgluestick.tar")

    def no_download(*a, **k):
        raise AssertionError("must not download when the file is in the hub folder")

    monkeypatch.setattr(torch.hub, "download_url_to_file", no_download)
    m = LightGlueStick({})
    with pytest.warns(UserWarning, match="does not exist"):
        m2 = LightGlueStick({"weights": str(tmp_path / "missing.tar")})
    ref = LightGlueStick({"weights": weights})
    for key, v in ref.state_dict().items():
        assert torch.equal(m.state_dict()[key], v) and torch.equal(m2.state_dict()[key], v), key


def test_offline_fails_fast_naming_url_and_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    seen = {}

    def offline(url, dst, *a, **k):
        seen["timeout"] = socket.getdefaulttimeout()
        raise OSError("[Errno -3] Temporary failure in name resolution")

    monkeypatch.setattr(torch.hub, "download_url_to_file", offline)
    previous = socket.getdefaulttimeout()
    t = time.perf_counter()
    with pytest.raises(FileNotFoundError) as e:
        LightGlueStick({"weights": None, "depth_confidence": 0.95})
    assert time.perf_counter() - t < 10
    msg = str(e.value)
    assert "\n" not in msg
    assert LightGlueStick.url in msg and str(tmp_path / "hub" / "checkpoints") in msg
    assert seen["timeout"] is not None and seen["timeout"] <= 30  # a short socket timeout, never a hang
    assert socket.getdefaulttimeout() == previous  # restored


# ----------------------------------------------------------------------------- utils, viz2d, TwoViewPipeline, run

def test_utils():
    import numpy as np

    from lightgluestick.utils import batch_to_np, numpy_image_to_torch

    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    t = numpy_image_to_torch(gray)
    assert t.shape == (1, 3, 4) and t.dtype == torch.float32 and t[0, 1, 1].item() == np.float32(5 / 255.0)
    assert numpy_image_to_torch(np.zeros((3, 4, 3), np.uint8)).shape == (3, 3, 4)
    with pytest.raises(ValueError):
        numpy_image_to_torch(np.zeros(5))
    pred = batch_to_np({"a": torch.ones(1, 2, 2), "n": 9, "v": {"b": torch.zeros(1, 3)}})
    assert pred["a"].shape == (2, 2) and pred["n"] == 9 and pred["v"]["b"].shape == (3,)


def _demo_pair(tmp_path, width=480):
    import cv2

    from lightgluestick.paths import DEMO_PAIR

    paths = []
    for i, src in enumerate(DEMO_PAIR):
        im = cv2.imread(str(src), cv2.IMREAD_GRAYSCALE)
        h = round(im.shape[0] * width / im.shape[1])
        paths.append(tmp_path / f"img{i + 1}.png")
        cv2.imwrite(str(paths[-1]), cv2.resize(im, (width, h), interpolation=cv2.INTER_AREA))
    return paths


def test_official_demo_script_logic(tmp_path):
    """The official demo, as its script does it (ALIKED: shipped weights), on the shipped pair."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lightgluestick.two_view_pipeline import TwoViewPipeline
    from lightgluestick.utils import batch_to_np, numpy_image_to_torch
    from lightgluestick.viz2d import plot_color_line_matches, plot_images, plot_keypoints, plot_lines, plot_matches

    img1, img2 = _demo_pair(tmp_path)
    conf = {
        "name": "two_view_pipeline", "use_lines": True,
        "extractor": {"name": "wireframe",
                      "point_extractor": {"name": "aliked", "trainable": False, "dense_outputs": True,
                                          "max_num_keypoints": 200, "force_num_keypoints": False},
                      "line_extractor": {"name": "lsd", "trainable": False, "max_num_lines": 60,
                                         "force_num_lines": False, "min_length": 15},
                      "wireframe_params": {"merge_points": True, "merge_line_endpoints": True, "nms_radius": 3}},
        "matcher": {"name": "lightgluestick", "depth_confidence": -1, "trainable": False},
        "ground_truth": {"from_pose_depth": False},
    }
    device = "cpu"
    pipeline_model = TwoViewPipeline(conf).to(device).eval()
    gray0, gray1 = cv2.imread(str(img1), 0), cv2.imread(str(img2), 0)
    torch_gray0, torch_gray1 = numpy_image_to_torch(gray0), numpy_image_to_torch(gray1)
    torch_gray0, torch_gray1 = torch_gray0.to(device)[None], torch_gray1.to(device)[None]
    x = {"view0": {"image": torch_gray0}, "view1": {"image": torch_gray1}}
    pred = pipeline_model(x)
    pred = batch_to_np(pred)
    kp0, kp1 = pred["keypoints0"], pred["keypoints1"]
    m0 = pred["matches0"]
    line_seg0, line_seg1 = pred["lines0"], pred["lines1"]
    line_matches = pred["line_matches0"]
    valid_matches = m0 != -1
    match_indices = m0[valid_matches]
    matched_kps0, matched_kps1 = kp0[valid_matches], kp1[match_indices]
    valid_matches = line_matches != -1
    match_indices = line_matches[valid_matches]
    matched_lines0, matched_lines1 = line_seg0[valid_matches], line_seg1[match_indices]
    assert len(matched_kps0) > 20 and len(matched_lines0) > 5
    assert line_seg0.shape[1:] == (2, 2) and len(line_seg0) <= 60
    assert len(kp0) - int(pred["num_junctions0"]) <= 200

    img0, img1_ = cv2.cvtColor(gray0, cv2.COLOR_GRAY2BGR), cv2.cvtColor(gray1, cv2.COLOR_GRAY2BGR)
    plot_images([img0, img1_], ["Image 1 - detected lines", "Image 2 - detected lines"], dpi=200, pad=2.0)
    plot_lines([line_seg0, line_seg1], ps=4, lw=2)
    plt.savefig(tmp_path / "detected_lines.png")
    plot_images([img0, img1_], ["Image 1 - detected points", "Image 2 - detected points"], dpi=200, pad=2.0)
    plot_keypoints([kp0, kp1], colors="c")
    plt.savefig(tmp_path / "detected_points.png")
    plot_images([img0, img1_], ["Image 1 - line matches", "Image 2 - line matches"], dpi=200, pad=2.0)
    plot_color_line_matches([matched_lines0, matched_lines1], lw=2)
    assert len(plt.gcf().axes[0].lines) == len(matched_lines0)
    plt.savefig(tmp_path / "line_matches.png")
    plot_images([img0, img1_], ["Image 1 - point matches", "Image 2 - point matches"], dpi=200, pad=2.0)
    plot_matches(matched_kps0, matched_kps1, "green", lw=1, ps=0)
    plt.savefig(tmp_path / "point_matches.png")
    plt.close("all")
    for name in ("detected_lines", "detected_points", "line_matches", "point_matches"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000


def test_two_view_pipeline_refusals(tmp_path, monkeypatch):
    from lightgluestick.two_view_pipeline import TwoViewPipeline

    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    with pytest.raises(ValueError, match="superpoint_v1.pth|SuperPoint"):
        TwoViewPipeline({"extractor": {"name": "wireframe", "point_extractor": {"name": "superpoint"}}})
    with pytest.raises(ValueError, match="max_num_keypont"):
        TwoViewPipeline({"extractor": {"name": "wireframe", "point_extractor": {"name": "aliked", "max_num_keypont": 5}}})
    with pytest.raises(ValueError, match="nms_radius"):
        TwoViewPipeline({"extractor": {"point_extractor": {"name": "aliked", "nms_radius": 2}}})
    with pytest.raises(ValueError, match="ground truth"):
        TwoViewPipeline({"extractor": {"point_extractor": {"name": "aliked"}}, "ground_truth": {"name": "homography"}})


def test_two_view_pipeline_superpoint_when_its_weights_are_given(fixtures_dir, tmp_path):
    """SuperPoint (the fixture's random weights) with the official matcher conf: the official front-end."""
    pytest.importorskip("pytlsd")
    sp = fixtures_dir / "frontend_parity" / "superpoint_weights.pt"
    lg = fixtures_dir / "lightgluestick_parity" / "weights.pt"
    if not (sp.is_file() and lg.is_file()):
        pytest.skip("fixture weights not found")
    import cv2

    from lightgluestick.two_view_pipeline import TwoViewPipeline
    from lightgluestick.utils import numpy_image_to_torch

    pipe = TwoViewPipeline({
        "extractor": {"name": "wireframe",
                      "point_extractor": {"name": "superpoint", "max_num_keypoints": 128, "weights": str(sp)},
                      "line_extractor": {"name": "lsd", "max_num_lines": 40, "min_length": 15}},
        "matcher": {"name": "lightgluestick", "weights": str(lg)}}).eval()
    gray = cv2.imread(str(fixtures_dir / "frontend_parity" / "image0.png"), 0)
    im = numpy_image_to_torch(gray)[None]
    pred = pipe({"view0": {"image": im}, "view1": {"image": im}})
    assert pred["keypoints0"].shape[1] == pred["matches0"].shape[1] <= 128 + 80
    n = pred["keypoints0"].shape[1]
    assert pred["pl_associativity0"].shape == (1, n, n) and pred["pl_associativity0"].dtype == torch.bool
    assert pred["lines0"].shape[1] <= 40 and pred["num_junctions0"].dtype == torch.long


def test_run_command_line(tmp_path, monkeypatch, capsys):
    import matplotlib

    matplotlib.use("Agg")
    from lightgluestick.run import PICTURES, main

    img1, img2 = _demo_pair(tmp_path, width=400)
    monkeypatch.chdir(tmp_path)
    rc = main(["-img1", str(img1), "-img2", str(img2), "--max_pts", "150", "--max_lines", "40", "--skip-imshow"])
    assert rc == 0, capsys.readouterr().err
    assert "point matches" in capsys.readouterr().out
    for name in PICTURES:
        assert (tmp_path / name).is_file()
    assert main(["-img1", str(tmp_path / "nope.jpg"), "-img2", str(img2), "--skip-imshow"]) == 2
    err = capsys.readouterr().err.strip()
    assert "nope.jpg" in err and "\n" not in err
    with pytest.raises(SystemExit) as e:
        main(["--max_pts", "many"])
    assert e.value.code == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- beside the official package

def test_version_names_the_owner_and_warns_about_a_second_claim(monkeypatch, capsys):
    from lightgluestick.cli import main

    monkeypatch.setattr(importlib.metadata, "packages_distributions", lambda: {"lightgluestick": ["lightgluestick"]})
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    out = capsys.readouterr()
    assert e.value.code == 0 and lightgluestick.__version__ in out.out and "distribution lightgluestick" in out.out
    assert out.err == ""
    claims = {"lightgluestick": ["lightgluestick", "LightGlueStick-official"]}
    monkeypatch.setattr(importlib.metadata, "packages_distributions", lambda: claims)
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    out = capsys.readouterr()
    assert e.value.code == 0 and lightgluestick.__version__ in out.out
    assert "warning" in out.err and "LightGlueStick-official" in out.err and "lightgluestick" in out.err
