"""Frontend (one image in, the wireframe out), Pipeline composition, given segments, the matcher's
defaults read from its checkpoint, EXIF orientation, the JSON schema and viz2d."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

cv2 = pytest.importorskip("cv2")

from _cli_run import main_err  # noqa: E402  (after importorskip)

from lightgluestick import Frontend, FrontendConfig, LightGlueStick, Pipeline  # noqa: E402  (after importorskip)
from lightgluestick_lab.eval.datasets import read_line_groups, read_segments  # noqa: E402  (after importorskip)


@pytest.fixture(scope="module")
def boat(data_dir):
    d = data_dir / "line_matching_benchmark" / "boat"
    if not (d / "ed1.txt").exists():
        pytest.skip("line_matching_benchmark/boat not present")
    return d


@pytest.fixture(scope="module")
def small_pipe():
    return Pipeline(max_keypoints=512, max_lines=120, device="cpu")


def test_frontend_builds_no_matcher_and_matches_pipeline_extract(boat, small_pipe):
    fe = Frontend(max_keypoints=512, max_lines=120, device="cpu")
    assert not hasattr(fe, "matcher")
    wf = fe.extract(str(boat / "img1.png"))
    ref = small_pipe.extract(str(boat / "img1.png"))
    assert torch.equal(wf.nodes, ref.nodes) and torch.equal(wf.lines_junc_idx, ref.lines_junc_idx)
    assert wf.num_junctions > 0 and wf.scale == (1.0, 1.0)
    # one FrontendConfig holds the defaults; keyword overrides replace them
    assert FrontendConfig().max_keypoints == 2048 and fe.config.max_keypoints == 512
    with pytest.raises(TypeError, match="unknown front-end option"):
        Frontend(max_keypoint=3)


def test_pipeline_composes_given_stages(small_pipe):
    fe = small_pipe.frontend
    pipe = Pipeline(fe, small_pipe.matcher)
    assert pipe.frontend is fe and pipe.matcher is small_pipe.matcher
    with pytest.raises(TypeError, match="either a frontend or front-end options"):
        Pipeline(fe, max_lines=3)


def test_given_segments_are_used_as_given(boat, small_pipe):
    """EDLines segments of the line matching benchmark: result.lines are exactly them and the line
    matches index their rows, so the benchmark's ground truth can be read directly."""
    s0, s1 = read_segments(boat / "ed1.txt"), read_segments(boat / "ed6.txt")
    r = small_pipe.match(str(boat / "img1.png"), str(boat / "img6.png"), segments0=s0, segments1=s1)
    np.testing.assert_allclose(r.lines0, s0, atol=1e-4)
    np.testing.assert_allclose(r.lines1, s1, atol=1e-4)
    lm = r.line_matches
    assert len(lm) > 10 and lm[:, 0].max() < len(s0) and lm[:, 1].max() < len(s1)
    groups = read_line_groups(boat / "ed_GroundTruthMatches.txt", len(s0), len(s1))
    gt = {(int(i), int(j)) for g0, g1 in groups for i in g0 for j in g1}
    in_gt = np.mean([(int(i), int(j)) in gt for i, j in lm])  # the GT lists annotated lines only
    # geometric check with the pair's homography: both endpoints of lines1[j] near the mapped line of lines0[i]
    H = np.loadtxt(boat / "H1to6p")
    e0 = np.concatenate([s0[lm[:, 0]], np.ones((len(lm), 2, 1))], -1) @ H.T
    e0 = e0[..., :2] / e0[..., 2:]
    d = e0[:, 1] - e0[:, 0]
    n = np.stack([-d[:, 1], d[:, 0]], -1) / np.linalg.norm(d, axis=-1, keepdims=True)
    dist = np.abs(((s1[lm[:, 1]] - e0[:, None, 0]) * n[:, None]).sum(-1)).max(1)
    consistent = np.mean(dist < 5)
    assert in_gt > 0.4 and consistent > 0.6, (in_gt, consistent)  # a wrong row mapping gives ~0


def test_given_segments_through_frontend_extract_keep_row_indices(boat):
    fe = Frontend(max_keypoints=256, device="cpu", resize=400)
    s0 = read_segments(boat / "ed1.txt")
    wf = fe.extract(str(boat / "img1.png"), segments=s0)
    rows = wf.line_index.numpy()
    _, segs = fe.to_original(wf)
    np.testing.assert_allclose(segs.numpy(), s0[rows], atol=1e-3)  # back in the original pixels
    with pytest.raises(ValueError, match="shape"):
        fe.extract(str(boat / "img1.png"), segments=np.zeros((3, 3)))


def test_matcher_options_default_to_the_checkpoint(small_pipe, tmp_path):
    m = LightGlueStick.from_pretrained("aliked")
    sd, ref = m.state_dict(), small_pipe.matcher.state_dict()
    assert all(torch.equal(sd[k], ref[k]) for k in ref)
    from lightgluestick.matching import save_checkpoint

    m.conf.filter_threshold = 0.37  # a calibrated threshold stored in the checkpoint's config
    path = save_checkpoint(m, tmp_path / "cal.pth")
    assert LightGlueStick(weights=path).conf.filter_threshold == pytest.approx(0.37)
    assert LightGlueStick(weights=path, filter_threshold=0.2).conf.filter_threshold == pytest.approx(0.2)
    pipe = Pipeline(weights=str(path), max_keypoints=64, device="cpu")
    assert pipe.matcher.conf.filter_threshold == pytest.approx(0.37)  # not overridden by the Pipeline


def test_exif_rotated_jpeg_gives_the_upright_matches(boat, tmp_path):
    from PIL import Image

    up = cv2.cvtColor(cv2.imread(str(boat / "img1.png")), cv2.COLOR_BGR2RGB)
    up = cv2.resize(up, (320, 240))
    sensor = np.ascontiguousarray(np.rot90(up, k=1))  # stored rotated; orientation 6 = rotate 90 CW to view
    im = Image.fromarray(sensor)
    exif = im.getexif()
    exif[0x0112] = 6
    p_rot, p_up = tmp_path / "rot.jpg", tmp_path / "up.jpg"
    im.save(p_rot, exif=exif, quality=95)
    Image.fromarray(up).save(p_up, quality=95)
    pipe = Pipeline(max_keypoints=256, max_lines=60, device="cpu")
    other = tmp_path / "b.png"
    cv2.imwrite(str(other), cv2.resize(cv2.imread(str(boat / "img6.png")), (320, 240)))
    # exactly the upright pixels of the sensor image ...
    fe = pipe.frontend
    sensor_px = Frontend(max_keypoints=64, device="cpu", exif=False).load(str(p_rot))[0]
    upright_px = torch.rot90(sensor_px, k=-1, dims=(1, 2))
    assert torch.equal(fe.load(str(p_rot))[0], upright_px)
    # ... so the same matches as the upright array, and about as many as the upright original
    b = pipe.match(str(p_rot), str(other))
    c = pipe.match(upright_px, str(other))
    np.testing.assert_array_equal(b.point_matches, c.point_matches)
    assert b.image_sizes[0] == (320, 240)
    a = pipe.match(str(p_up), str(other))
    assert len(b.point_matches) > 0.8 * len(a.point_matches) > 10
    # exif=False keeps the sensor orientation
    raw = Frontend(max_keypoints=64, device="cpu", exif=False).load(str(p_rot))[1]
    assert raw == (240, 320)


def test_json_schema(small_pipe, boat, tmp_path):
    r = small_pipe.match(str(boat / "img1.png"), str(boat / "img6.png"))
    text = r.to_json()
    d = json.loads(text)
    assert d["schema_version"] == 3 and "junctions" in d["conventions"]["keypoints"]
    xy = np.array(d["point_match_xy"])
    pm = np.array(d["point_matches"])[:, :2].astype(int)
    np.testing.assert_allclose(xy[:, :2], np.array(d["keypoints0"])[pm[:, 0]])
    np.testing.assert_allclose(xy[:, 2:], np.array(d["keypoints1"])[pm[:, 1]])
    assert np.array(d["line_match_xy"]).shape == (len(d["line_matches"]), 4, 2)
    # floats are rounded as floats: no float32 widening like 780.7999877929688
    nums = np.array(d["keypoints0"] + d["keypoints1"]).ravel().tolist()
    assert all(len(repr(v)) <= 10 for v in nums), max(nums, key=lambda v: len(repr(v)))
    assert all(round(v, 3) == v for v in nums)


def test_viz2d_draws_into_the_current_figure_and_keeps_the_backend():
    import matplotlib

    backend = matplotlib.get_backend()
    import matplotlib.pyplot as plt

    from lightgluestick import viz2d

    im = np.zeros((100, 200, 3), np.uint8)
    axes = viz2d.plot_images([im, im])
    fig = plt.gcf()
    assert fig.get_size_inches()[1] == pytest.approx(viz2d.FIGURE_HEIGHT)
    big = viz2d.plot_images([np.zeros((3000, 4000), np.uint8)] * 2)
    assert plt.gcf().get_size_inches()[1] == pytest.approx(viz2d.FIGURE_HEIGHT)  # not growing with pixels
    plt.figure(fig.number)
    k = np.array([[10.0, 10.0], [50.0, 60.0]])
    viz2d.plot_matches(k, k + 1, scores=np.array([0.2, 0.9]))
    viz2d.plot_lines([np.array([[[0, 0], [50, 50]]])] * 2)
    viz2d.plot_line_matches(np.array([[[0, 0], [50, 50]]]), np.array([[[1, 1], [51, 51]]]))
    assert len(fig.artists) + len(fig.patches) >= 2  # the two match lines
    assert any(ax.get_label() == "<colorbar>" for ax in fig.axes)
    assert matplotlib.get_backend() == backend
    plt.close("all")
    del axes, big


def test_cli_pictures_include_inliers(tmp_path, boat, capsys):
    from lightgluestick.cli import main

    a, b = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(a), cv2.resize(cv2.imread(str(boat / "img1.png")), (400, 300)))
    cv2.imwrite(str(b), cv2.resize(cv2.imread(str(boat / "img6.png")), (400, 300)))
    out = tmp_path / "out"
    assert main(["match", str(a), str(b), "--out", str(out), "--max-keypoints", "256", "--max-lines", "60"]) == 0
    for name in ("lines", "line_matches", "point_matches", "inliers"):
        png = cv2.imread(str(out / f"{name}.png"))
        assert png is not None and png.shape[0] < 1000  # capped figure size


def test_extractor_precision_modes_keep_the_fp32_features():
    """FrontendConfig.precision: reduced modes run the extractor under autocast and return float32
    features close to fp32's (on a 256 px demo image: >= 95 % of the nodes (junctions + keypoints) within 0.5 px, matched
    descriptors at cosine > 0.98); "auto" never picks a mode this CPU runs slower; bad values fail."""
    from lightgluestick.matching.lightgluestick import bf16_faster_on_cpu
    from lightgluestick.paths import DEMO_PAIR

    ref = Frontend(device="cpu", max_keypoints=256, max_lines=40, resize=256).extract(str(DEMO_PAIR[0]))
    assert ref.nodes.shape[0] > 100
    for mode in ("bf16", "fp16"):
        fe = Frontend(device="cpu", max_keypoints=256, max_lines=40, resize=256, precision=mode)
        assert fe.compute_dtype == (torch.bfloat16 if mode == "bf16" else torch.float16)
        wf = fe.extract(str(DEMO_PAIR[0]))
        assert wf.nodes.dtype == torch.float32 and wf.node_descriptors.dtype == torch.float32
        assert torch.equal(wf.orig_lines, ref.orig_lines)  # segments do not depend on the network
        d = torch.cdist(ref.nodes, wf.nodes)
        nearest, j = d.min(1)
        close = nearest < 0.5
        assert close.float().mean() >= 0.95, (mode, close.float().mean())
        cos = (ref.node_descriptors[close] * wf.node_descriptors[j[close]]).sum(-1)
        assert cos.min() > 0.98, (mode, cos.min())
    auto = Frontend(device="cpu", max_keypoints=16, max_lines=4, precision="auto")
    assert auto.compute_dtype == (torch.bfloat16 if bf16_faster_on_cpu() else torch.float32)
    with pytest.raises(ValueError, match="precision"):
        FrontendConfig(precision="int8").validate()
    assert Pipeline(device="cpu", max_keypoints=16, max_lines=4, precision="fp16").frontend.compute_dtype == torch.float16


def test_pipeline_merge_radius_defaults_to_the_checkpoints(tmp_path):
    """The radius stored in a checkpoint's meta (training recipe or 'frontend') is the Pipeline's default;
    an explicit merge_radius overrides it; a checkpoint that says nothing keeps FrontendConfig's."""
    from lightgluestick.frontend import FrontendConfig
    from lightgluestick.matching import save_checkpoint

    default = FrontendConfig().merge_radius
    m = LightGlueStick(input_dim=128, n_layers=1)
    trained = save_checkpoint(m, tmp_path / "r4.pth", meta={"recipe": {"merge_radius": 4.0, "max_keypoints": 512}})
    explicit = save_checkpoint(m, tmp_path / "r2.pth", meta={"recipe": {"merge_radius": 4.0},
                                                             "frontend": {"merge_radius": 2.0}})
    silent = save_checkpoint(m, tmp_path / "none.pth", meta={"recipe": {"max_lines": 100}})
    m4 = LightGlueStick(weights=trained)
    assert m4.trained_frontend == {"merge_radius": 4.0}
    assert LightGlueStick(weights=explicit).trained_frontend == {"merge_radius": 2.0}  # "frontend" wins over the recipe
    assert LightGlueStick(weights=silent).trained_frontend == {}
    kw = dict(max_keypoints=64, max_lines=20, device="cpu")
    assert Pipeline(weights=str(trained), **kw).merge_radius == 4.0
    assert Pipeline(weights=str(trained), merge_radius=2.5, **kw).merge_radius == 2.5  # explicit wins
    assert Pipeline(weights=str(silent), merge_radius=None, **kw).merge_radius == default
    fe = Frontend(merge_radius=3.5, **kw)  # a given front-end keeps its own radius
    assert Pipeline(fe, m4).merge_radius == 3.5
    bad = save_checkpoint(m, tmp_path / "bad.pth", meta={"recipe": {"merge_radius": -1}})
    with pytest.raises(ValueError, match="merge_radius must be a positive number"):
        LightGlueStick(weights=bad)
    for r in (0, -1.0, float("nan"), float("inf"), True, "3"):  # an infinite radius would merge every endpoint
        with pytest.raises(ValueError, match="merge_radius must be a positive, finite number"):
            FrontendConfig(merge_radius=r).validate()


def test_shipped_weights_and_their_merge_radius(tmp_path):
    """Weights whose meta says they were trained at radius 4 (their recipe) give 4; the default weights
    (a conversion, never trained here) say nothing and keep FrontendConfig's 3."""
    from lightgluestick.frontend import FrontendConfig
    from lightgluestick.matching import LightGlueStick, read_checkpoint, save_checkpoint
    from lightgluestick.matching.checkpoints import trained_frontend

    r4 = save_checkpoint(LightGlueStick(features="aliked"), tmp_path / "r4.pth", meta={"recipe": {"merge_radius": 4.0}})
    assert trained_frontend(read_checkpoint(r4)["meta"]) == {"merge_radius": 4.0}
    assert trained_frontend(read_checkpoint("aliked-lightglue-endpoints")["meta"]) == {}
    assert FrontendConfig().merge_radius == 3.0


def test_zero_length_given_segments_are_left_out_and_rows_still_index_the_given_ones(boat, small_pipe):
    s0, s1 = read_segments(boat / "ed1.txt"), read_segments(boat / "ed6.txt")
    point = np.array([[[100.0, 100.0], [100.0, 100.0]]], np.float32)
    g0 = np.concatenate([point, s0, point.copy()])  # rows 0 and L + 1 have coinciding endpoints
    with pytest.warns(UserWarning, match=rf"2 of the {len(g0)} given segments are shorter than 1 px"):
        r = small_pipe.match(str(boat / "img1.png"), str(boat / "img6.png"), segments0=g0, segments1=s1)
    np.testing.assert_allclose(r.lines0, g0, atol=1e-4)  # the given rows, as given
    lm = r.line_matches
    assert len(lm) > 10 and not np.isin(lm[:, 0], [0, len(g0) - 1]).any()
    ref = small_pipe.match(str(boat / "img1.png"), str(boat / "img6.png"), segments0=s0, segments1=s1)
    np.testing.assert_array_equal(lm[:, 0] - 1, ref.line_matches[:, 0])  # the same matches, one row further
    np.testing.assert_array_equal(lm[:, 1], ref.line_matches[:, 1])
# ==== pixel limits, devices, and one meaning for 0 and None of the front-end's limits ===========================

def test_large_image_refused_with_a_message_naming_resize(tmp_path):
    p = tmp_path / "big.png"
    cv2.imwrite(str(p), np.zeros((300, 400), np.uint8))
    pipe = Pipeline(max_keypoints=64, max_lines=10, device="cpu", max_pixels=100_000)
    with pytest.raises(ValueError, match=r"400x300 \(0.1 MP\).*over max_pixels.*resize=N"):
        pipe.match(p, p)
    # with a resize under the limit the same image runs, results in the original pixels
    small = Pipeline(max_keypoints=64, max_lines=10, device="cpu", max_pixels=100_000, resize=320)
    r = small.match(p, p)
    assert r.image_sizes == ((400, 300), (400, 300))


def test_default_pixel_limit_refuses_a_12_mp_photo_at_full_size_before_features(tmp_path):
    p = tmp_path / "photo.jpg"
    cv2.imwrite(str(p), np.zeros((3000, 4000), np.uint8))
    with pytest.raises(ValueError, match="resize"):
        Pipeline(max_keypoints=64, device="cpu", resize=None).match(p, p)


def test_unavailable_devices(capsys, pair):
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            Pipeline(device="cuda", max_keypoints=64)
        code, err = main_err(["match", *pair, "--device", "cuda", "--no-plots"], capsys)
        assert code == 2 and "CUDA is not available" in err
    code, err = main_err(["match", *pair, "--device", "mps", "--no-plots"], capsys)
    if not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
        assert code == 2 and "not available" in err and "internal error" not in err
    code, err = main_err(["match", *pair, "--device", "banana", "--no-plots"], capsys)
    assert code == 2 and "invalid device" in err


def test_zero_means_none_for_keypoints_and_lines(pair):
    a, b = pair
    no_kp = Pipeline(max_keypoints=0, max_lines=60, device="cpu").match(a, b)
    assert len(no_kp.keypoints0) == no_kp.num_junctions0 > 0  # the graph holds only junctions
    no_lines = Pipeline(max_keypoints=128, max_lines=0, device="cpu").match(a, b)
    assert len(no_lines.lines0) == 0 and no_lines.num_junctions0 == 0 and len(no_lines.keypoints0) > 0
    unlimited = Pipeline(max_keypoints=None, max_lines=None, device="cpu").match(a, b)
    capped = Pipeline(max_keypoints=32, max_lines=5, device="cpu").match(a, b)
    assert len(unlimited.lines0) > len(capped.lines0) == 5
    assert len(unlimited.keypoints0) - unlimited.num_junctions0 > 32 >= len(capped.keypoints0) - capped.num_junctions0
    with pytest.raises(ValueError, match="0: none"):
        Pipeline(max_keypoints=-1)

# ==== end of the pixel-limit, device and limit tests ===========================================================
