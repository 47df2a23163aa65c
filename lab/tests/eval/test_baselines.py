"""Baseline matchers: known answers on synthetic inputs, LightGlue+endpoints and LBD on real data."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from lightgluestick_lab import baselines as bl

needs_lbd = pytest.mark.skipif(not bl.lbd_available(), reason="the LBD baseline needs OpenCV's contrib modules "
                               "(cv2.line_descriptor); opencv-python has none")


def _permuted_pair(n=120, n_lines=20, dim=128, seed=0):
    """Image 1 = image 0 with nodes and lines permuted (junctions stay first) and endpoints flipped.

    Returns the input dict, ``inv`` (node i of image 0 -> node of image 1) and ``linv`` (line l of
    image 0 -> line of image 1).
    """
    g = torch.Generator().manual_seed(seed)
    J = 2 * n_lines
    k0 = torch.rand(1, n, 2, generator=g) * torch.tensor([640.0, 480.0])
    d0 = torch.nn.functional.normalize(torch.randn(1, n, dim, generator=g), dim=-1)
    perm = torch.cat([torch.randperm(J, generator=g), J + torch.randperm(n - J, generator=g)])
    inv = torch.argsort(perm)
    idx0 = torch.arange(J).reshape(1, n_lines, 2)
    lperm = torch.randperm(n_lines, generator=g)  # line m of image 1 = line lperm[m] of image 0
    idx1 = inv[idx0[0][lperm]].flip(-1)[None]  # endpoint order reversed on purpose
    k1, d1 = k0[:, perm], d0[:, perm]
    size = {"image_size": torch.tensor([[640.0, 480.0]])}
    data = {
        "keypoints0": k0, "keypoints1": k1, "descriptors0": d0, "descriptors1": d1,
        "keypoint_scores0": torch.ones(1, n), "keypoint_scores1": torch.ones(1, n),
        "lines0": k0[0][idx0[0]][None], "lines1": k1[0][idx1[0]][None],
        "lines_junc_idx0": idx0, "lines_junc_idx1": idx1,
        "line_scores0": torch.ones(1, n_lines), "line_scores1": torch.ones(1, n_lines),
        "view0": dict(size), "view1": dict(size),
    }
    return data, inv, torch.argsort(lperm)


def _assert_consistent(out, n0, n1, l0, l1):
    m0, m1 = out["matches0"][0], out["matches1"][0]
    assert m0.shape == (n0,) and m1.shape == (n1,) and m0.dtype == torch.int64
    assert int(m0.max()) < n1 and int(m0.min()) >= -1 and int(m1.max()) < n0
    valid = m0 >= 0
    assert (m1[m0[valid]] == torch.nonzero(valid).reshape(-1)).all()  # one-to-one, both directions
    lm0, lm1 = out["line_matches0"][0], out["line_matches1"][0]
    assert lm0.shape == (l0,) and lm1.shape == (l1,)
    lv = lm0 >= 0
    assert (lm1[lm0[lv]] == torch.nonzero(lv).reshape(-1)).all()
    for k in ("matching_scores0", "matching_scores1", "line_matching_scores0", "line_matching_scores1"):
        s = out[k]
        assert ((s >= 0) & (s <= 1)).all(), k


# ----------------------------------------------------------------------------- helpers
def test_mutual_nn_hand_case():
    s = torch.tensor([[[0.9, 0.1, 0.0], [0.8, 0.2, 0.1], [0.0, 0.3, 0.7]]])
    m0, m1, s0, s1 = bl.mutual_nn(s)
    assert m0.tolist() == [[0, -1, 2]] and m1.tolist() == [[0, -1, 2]]
    assert torch.allclose(s0, torch.tensor([[0.9, 0.0, 0.7]]))
    m0, m1, _, _ = bl.mutual_nn(s, threshold=0.8)
    assert m0.tolist() == [[0, -1, -1]] and m1.tolist() == [[0, -1, -1]]
    e0, e1, _, _ = bl.mutual_nn(torch.zeros(1, 0, 3))
    assert e0.shape == (1, 0) and e1.tolist() == [[-1, -1, -1]]


def test_endpoint_line_scores_hand_case():
    # 4 nodes per image, one line (0, 1) in image 0; lines (2, 3) and (3, 2) in image 1
    s = torch.zeros(1, 4, 4)
    s[0, 0, 2], s[0, 1, 3] = 0.8, 0.6  # same order: 0.5 * (0.8 + 0.6) = 0.7
    s[0, 0, 3], s[0, 1, 2] = 0.1, 0.2  # swapped:    0.5 * (0.1 + 0.2) = 0.15
    idx0 = torch.tensor([[[0, 1]]])
    idx1 = torch.tensor([[[2, 3], [3, 2]]])
    out = bl.endpoint_line_scores(s, idx0, idx1)
    assert torch.allclose(out, torch.tensor([[[0.7, 0.7]]]))  # endpoint-order agnostic
    s[0, 0, 3], s[0, 1, 2] = 0.9, 0.9
    assert torch.allclose(bl.endpoint_line_scores(s, idx0, idx1), torch.tensor([[[0.9, 0.9]]]))


# ----------------------------------------------------------------------------- nearest neighbour
def test_nn_recovers_permutation_points_and_lines():
    data, inv, linv = _permuted_pair()
    before = copy.deepcopy(data)
    out = bl.NearestNeighbour()(data)
    assert torch.equal(out["matches0"][0], inv)
    assert torch.equal(out["line_matches0"][0], linv)
    assert torch.allclose(out["matching_scores0"], torch.ones(1, 120))  # (1 + cos) / 2 with cos = 1
    _assert_consistent(out, 120, 120, 20, 20)
    for k, v in before.items():  # inputs untouched
        if torch.is_tensor(v):
            assert torch.equal(v, data[k]), k


def test_nn_threshold_and_ratio():
    d0 = torch.nn.functional.normalize(torch.tensor([[[1.0, 0.0], [1.0, 0.021], [0.0, 1.0]]]), dim=-1)
    d1 = torch.nn.functional.normalize(torch.tensor([[[1.0, 0.01], [0.6, 0.8]]]), dim=-1)
    data = {"keypoints0": torch.zeros(1, 3, 2), "keypoints1": torch.zeros(1, 2, 2),
            "descriptors0": d0, "descriptors1": d1}
    plain = bl.NearestNeighbour()(data)
    assert plain["matches0"].tolist() == [[0, -1, 1]]  # node 2 ↔ 1 is mutual (cos 0.8)
    assert plain["line_matches0"].shape == (1, 0)
    assert bl.NearestNeighbour(threshold=0.9)(data)["matches0"].tolist() == [[0, -1, -1]]
    # node 0 of image 1 has two near-identical candidates (nodes 0 and 1 of image 0): 0 ↔ 0 fails the ratio
    assert bl.NearestNeighbour(ratio=0.8)(data)["matches0"].tolist() == [[-1, -1, 1]]
    with pytest.raises(ValueError, match="ratio"):
        bl.NearestNeighbour(ratio=1.5)


def test_input_validation():
    data, _, _ = _permuted_pair()
    nn = bl.NearestNeighbour()
    bad = dict(data, keypoints0=data["keypoints0"][0])
    with pytest.raises(ValueError, match="keypoints0"):
        nn(bad)
    bad = dict(data, descriptors1=data["descriptors1"][:, :5])
    with pytest.raises(ValueError, match="descriptors1"):
        nn(bad)
    bad = dict(data, lines_junc_idx0=data["lines_junc_idx0"] + 1000)
    with pytest.raises(ValueError, match="lines_junc_idx0"):
        nn(bad)
    with pytest.raises(TypeError):
        nn([1, 2])
    with pytest.raises(ValueError, match="unknown baseline"):
        bl.build_baseline("sift")


# ----------------------------------------------------------------------------- LightGlue + endpoints
@pytest.fixture(scope="module")
def lg():
    from lightgluestick.weights import WeightsNotFoundError

    try:
        return bl.LightGlueEndpoints()
    except WeightsNotFoundError as e:
        pytest.skip(str(e))


def test_lg_endpoints_runs_and_recovers_permutation(lg):
    data, inv, linv = _permuted_pair()
    before = copy.deepcopy(data)
    out = lg(data)
    _assert_consistent(out, 120, 120, 20, 20)
    assert out["log_assignment"].shape == (1, 121, 121)
    # identical descriptors at permuted, identical positions: LightGlue finds (almost) all of them
    assert (out["matches0"][0] == inv).float().mean() > 0.9
    assert (out["line_matches0"][0] == linv).float().mean() > 0.9
    # the line score is 0.5 * (P(e0) + P(e1)) of the matched endpoints
    P = out["log_assignment"][0, :-1, :-1].exp()
    l1 = int(out["line_matches0"][0, 0])
    i0, i1 = data["lines_junc_idx0"][0, 0], data["lines_junc_idx1"][0, l1]
    expect = 0.5 * max(P[i0[0], i1[0]] + P[i0[1], i1[1]], P[i0[0], i1[1]] + P[i0[1], i1[0]])
    assert float(out["line_matching_scores0"][0, 0]) == pytest.approx(float(expect), rel=1e-5)
    for k, v in before.items():
        if torch.is_tensor(v):
            assert torch.equal(v, data[k]), k


def test_lightglue_points_only(lg):
    data, inv, _ = _permuted_pair()
    out = bl.build_baseline("lightglue")(data)
    _assert_consistent(out, 120, 120, 20, 20)
    assert (out["matches0"][0, :40] == -1).all()  # junction nodes are not matched
    assert (out["line_matches0"] == -1).all()
    assert (out["matches0"][0, 40:] == inv[40:]).float().mean() > 0.9


def test_lg_endpoints_errors(lg):
    data, _, _ = _permuted_pair(dim=64)
    with pytest.raises(ValueError, match="128"):
        lg(data)
    with pytest.raises(ValueError, match="width_confidence"):
        bl.LightGlueEndpoints(width_confidence=0.99)


# ----------------------------------------------------------------------------- LBD
def _lbd_data(seg0, seg1):
    return {"keypoints0": torch.zeros(1, 1, 2), "keypoints1": torch.zeros(1, 1, 2),
            "orig_lines0": torch.as_tensor(seg0, dtype=torch.float32)[None],
            "orig_lines1": torch.as_tensor(seg1, dtype=torch.float32)[None]}


@needs_lbd
def test_lbd_same_lines_identity(data_dir):
    from lightgluestick.io import load_image
    from lightgluestick_lab.eval.datasets import read_segments

    folder = data_dir / "line_matching_benchmark" / "building_rotation"
    if not folder.is_dir():
        pytest.skip(f"shared data not found: {folder}")
    seg = read_segments(folder / "lsd1.txt")
    img, _ = load_image(folder / "1.jpg")
    out = bl.LBD()(_lbd_data(seg, seg), image0=img, image1=img)
    lm0 = out["line_matches0"][0]
    assert (lm0 == torch.arange(len(seg))).float().mean() > 0.95
    assert torch.allclose(out["line_matching_scores0"][0][lm0 >= 0], torch.ones(1))  # Hamming 0
    assert (out["matches0"] == -1).all()
    # on the real pair (rotation), LBD's cross-checked matches are mostly right against the real GT
    from lightgluestick_lab.eval.datasets import line_matching_benchmark

    pair = next(p for p in line_matching_benchmark(folder.parent) if p.name == "building_rotation")
    g = pair.gt_line_matches
    img1, _ = load_image(pair.image1_path)
    out = bl.LBD()(_lbd_data(g.segments0, g.segments1), image0=img, image1=img1)
    m0 = out["line_matches0"][0].numpy()
    i = np.nonzero(m0 >= 0)[0]
    assert len(i) > 50 and g.is_correct(np.stack([i, m0[i]], 1)).mean() > 0.6


@needs_lbd
def test_lbd_descriptor_matches_opencv_detection(data_dir):
    """Keylines built from segments give the descriptors OpenCV computes for its own detections."""
    import cv2

    path = data_dir / "oxford_affine" / "graf" / "img1.png"
    if not path.is_file():
        pytest.skip(f"shared data not found: {path}")
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    bd = cv2.line_descriptor.BinaryDescriptor.createBinaryDescriptor()
    kls = [k for k in bd.detect(gray) if k.octave == 0][:100]
    seg = np.array([[[k.startPointX, k.startPointY], [k.endPointX, k.endPointY]] for k in kls])
    d = seg[:, 1] - seg[:, 0]
    for k, (dx, dy) in zip(kls, d, strict=True):
        # the two fields we set differently from EDLines: the support length (rounded segment length
        # instead of the edge-chain pixel count) and the direction (recomputed from the endpoints)
        k.numOfPixels = max(int(round(np.hypot(dx, dy))), 1)
        k.angle = float(np.arctan2(dy, dx))
    _, ref = bd.compute(gray, kls)
    ours = bl.LBD(orient=False).describe(gray, seg)
    np.testing.assert_array_equal(ours, ref)


@needs_lbd
def test_lbd_needs_images():
    seg = np.array([[[0.0, 0.0], [30.0, 0.0]]])
    with pytest.raises(ValueError, match="image0"):
        bl.LBD()(_lbd_data(seg, seg))
    out = bl.LBD()(_lbd_data(np.zeros((0, 2, 2)), seg), image0=np.zeros((40, 40), np.uint8),
                   image1=np.zeros((40, 40), np.uint8))
    assert out["line_matches0"].shape == (1, 0) and (out["line_matches1"] == -1).all()


@needs_lbd
def test_lbd_orientation_invariant(data_dir):
    """Endpoint order does not matter with orient=True (EDLines segments have no consistent order)."""
    from lightgluestick.io import load_image
    from lightgluestick_lab.eval.datasets import read_segments

    folder = data_dir / "line_matching_benchmark" / "building_rotation"
    if not folder.is_dir():
        pytest.skip(f"shared data not found: {folder}")
    seg0, seg1 = read_segments(folder / "ed1.txt")[:150], read_segments(folder / "ed2.txt")[:150]
    img0, _ = load_image(folder / "1.jpg")
    img1, _ = load_image(folder / "2.jpg")
    flipped = seg1.copy()
    flipped[::2] = flipped[::2, ::-1]
    a = bl.LBD()(_lbd_data(seg0, seg1), image0=img0, image1=img1)
    b = bl.LBD()(_lbd_data(seg0, flipped), image0=img0, image1=img1)
    assert torch.equal(a["line_matches0"], b["line_matches0"])
    # gradient orientation: every segment ends up with the gradient on its left
    import cv2

    gray = bl._to_gray_uint8(img0, "img0")
    o = bl.orient_by_gradient(gray, seg0)
    assert np.array_equal(bl.orient_by_gradient(gray, o[:, ::-1]), o)
    gx = cv2.Sobel(gray.astype(np.float32), cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(gray.astype(np.float32), cv2.CV_32F, 0, 1)
    mid = np.round(o.mean(1)).astype(int)
    d = o[:, 1] - o[:, 0]
    side = gx[mid[:, 1], mid[:, 0]] * -d[:, 1] + gy[mid[:, 1], mid[:, 0]] * d[:, 0]
    assert (side > 0).mean() > 0.9  # midpoint gradient agrees with the 16-sample mean almost always
