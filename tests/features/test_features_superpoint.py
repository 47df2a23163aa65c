"""SuperPoint: parity with the official front-end (../shared/fixtures/frontend_parity) and hand-made cases."""

from __future__ import annotations

import pytest
import torch
from _parity import assert_same_point_set

from lightgluestick.features import SuperPoint, sample_descriptors_corner, sample_descriptors_legacy
from lightgluestick.features.superpoint import simple_nms


@pytest.fixture(scope="module")
def sp_official(sp_weights):
    # the fixture's SuperPoint conf (README "Configs"): max 1024, the other values are the defaults
    return SuperPoint(weights=sp_weights, max_keypoints=1024, official_coordinates=True)


@pytest.fixture(scope="module", params=[0, 1])
def case(request, fixtures_dir):
    d = torch.load(fixtures_dir / "frontend_parity" / f"frontend_image{request.param}.pt", weights_only=False)
    # exactly as the official utils.numpy_image_to_torch: division in float64, then float32
    image = torch.tensor(d["image_uint8"].numpy() / 255.0, dtype=torch.float)[None]
    return d, image


def _assert_matches_official(kp, sc, desc, kp_ref, sc_ref, desc_ref, tol=1e-5):
    """Our sparse SuperPoint output against the official one, under the rules of tests/_parity.py.

    Bitwise on the machine that made the fixture (CPU, 2 threads). Elsewhere (an AVX2-only CPU, other
    thread counts) convolutions may round differently (about 1e-7): then the sorted scores must agree to
    ``tol``, and the keypoints must agree as a matched set, where a near-tie (within ``tol``) at the
    top-k cut or inside an NMS window may swap a keypoint and reorder near-tied ones."""
    if torch.equal(kp, kp_ref) and torch.equal(sc, sc_ref) and torch.equal(desc, desc_ref):
        return
    assert kp.shape == kp_ref.shape
    torch.testing.assert_close(sc, sc_ref, atol=tol, rtol=0)  # both sorted by score: robust to swaps
    assert_same_point_set(kp, kp_ref, sc, sc_ref, desc, desc_ref, tol_px=1e-3, min_fraction=0.99,
                          score_tie=tol, score_atol=tol, desc_atol=1e-5)


def test_dense_outputs(sp_official, case):
    """Bitwise on the fixture's machine (CPU, 2 threads); about 1e-7 apart with other thread counts."""
    d, image = case
    with torch.no_grad():
        scores, dense = sp_official.dense_outputs(image[None])
    assert scores.shape == d["sp_dense_scores"].shape  # 8 floor(H/8) rows: 424 for H = 426
    assert dense.shape == d["sp_dense_descriptors"].shape
    torch.testing.assert_close(scores, d["sp_dense_scores"], atol=1e-6, rtol=0)
    torch.testing.assert_close(dense, d["sp_dense_descriptors"], atol=1e-6, rtol=0)


def test_sparse_outputs_match_official(sp_official, case):
    d, image = case
    f, extra = sp_official.extract(image, d["sp_keypoints"][0])  # extra points in official coordinates (+0.5)
    assert f.image_size == (image.shape[-1], image.shape[-2])
    _assert_matches_official(
        f.keypoints, f.scores, f.descriptors,
        d["sp_keypoints"][0], d["sp_keypoint_scores"][0], d["sp_descriptors"][0],
    )
    # the official keypoints as extra points reproduce their descriptors
    torch.testing.assert_close(extra, d["sp_descriptors"][0], atol=1e-6, rtol=0)


def test_package_convention_is_official_minus_half(sp_weights, case):
    d, image = case
    ex = SuperPoint(weights=sp_weights, max_keypoints=1024)  # official_coordinates=False
    f, extra = ex.extract(image, d["sp_keypoints"][0] - 0.5)
    ref_kp, ref_sc, ref_desc = d["sp_keypoints"][0] - 0.5, d["sp_keypoint_scores"][0], d["sp_descriptors"][0]
    order = torch.argsort(ref_sc, descending=True, stable=True)
    _assert_matches_official(f.keypoints, f.scores, f.descriptors, ref_kp[order], ref_sc[order], ref_desc[order])
    # integer pixel indices, and the score is the dense map at that pixel
    assert torch.equal(f.keypoints, f.keypoints.round())
    with torch.no_grad():
        dense_scores, _ = ex.dense_outputs(image[None])
    yx = f.keypoints.long()
    assert torch.equal(dense_scores[0, yx[:, 1], yx[:, 0]], f.scores)
    # junction descriptors at the keypoints (package convention, legacy sampler) = their descriptors
    torch.testing.assert_close(extra, ref_desc, atol=1e-6, rtol=0)


def test_junction_descriptors_corner_convention(sp_official, case):
    """The official wireframe's junction descriptors: corner sampler on the dense map."""
    d, image = case
    wf = d["wireframe"]
    nj = int(wf["num_junctions"])
    junctions, ref = wf["keypoints"][0, :nj], wf["descriptors"][0, :nj]
    dense = d["sp_dense_descriptors"]
    stride = image.shape[-2] // dense.shape[2]
    assert stride == 8
    # bilinear sampling: per-element arithmetic, but FMA contraction differs between CPU kernels
    torch.testing.assert_close(sample_descriptors_corner(dense, junctions, stride), ref, atol=1e-6, rtol=0)
    # the same through the extractor, in the detection pass
    ex = SuperPoint(weights=sp_official.weights_path, max_keypoints=1024, official_coordinates=True,
                    junction_sampling="corner")
    f, extra = ex.extract(image, junctions)
    torch.testing.assert_close(extra, ref, atol=1e-6, rtol=0)
    torch.testing.assert_close(f.scores, d["sp_keypoint_scores"][0], atol=1e-6, rtol=0)
    # the legacy sampler is a different formula
    legacy = sample_descriptors_legacy(dense, junctions - 0.5)
    assert (legacy - ref).abs().max() > 1e-4


def test_simple_nms_two_iterations():
    """Hand-made: 9 at x=1 suppresses x=0..2; x=3 survives iteration 1, x=5 iteration 2."""
    row = torch.tensor([0.0, 9, 8, 7, 6, 5, 0, 0])
    s = torch.zeros(1, 3, 8)
    s[0, 1] = row
    out = simple_nms(s, 1)
    assert out[0, 1].nonzero()[:, 0].tolist() == [1, 3, 5]
    assert out[0, 0].abs().sum() == 0 and out[0, 2].abs().sum() == 0
    assert torch.equal(out[0, 1, [1, 3, 5]], torch.tensor([9.0, 7, 5]))
    # plateau: equal neighbours are all kept (no suppression of ties)
    p = torch.zeros(1, 5, 5)
    p[0, 2, 1:3] = 1.0
    assert simple_nms(p, 1)[0].nonzero().tolist() == [[2, 1], [2, 2]]


def _peaks_map(points, h=424, w=640, value=0.5):
    s = torch.zeros(1, h, w)
    for y, x in points:
        s[0, y, x] = value
    return s


def test_border_removal_and_quirk(sp_weights):
    """Map-based borders by default; with border_from_image_size, H = 426 keeps rows 420-421."""
    pts = [(3, 100), (4, 120), (418, 200), (419, 210), (420, 300), (421, 310), (200, 636), (210, 635)]
    s = _peaks_map(pts)
    ex = SuperPoint(weights=sp_weights, official_coordinates=True, detection_threshold=0.1)
    kp, _ = ex._detect(s.clone(), (426, 640))
    got = {(int(y), int(x)) for x, y in kp.tolist()}
    assert got == {(4, 120), (418, 200), (419, 210), (210, 635)}
    ex_q = SuperPoint(weights=sp_weights, official_coordinates=True, detection_threshold=0.1,
                      border_from_image_size=True)
    kp, _ = ex_q._detect(s.clone(), (426, 640))
    got = {(int(y), int(x)) for x, y in kp.tolist()}
    assert got == {(4, 120), (418, 200), (419, 210), (420, 300), (421, 310), (210, 635)}


def test_threshold_is_strict_and_topk(sp_weights):
    s = _peaks_map([(50, 50)], value=0.5)
    s[0, 100, 100] = 0.5000001
    s[0, 200, 300] = 0.7
    ex = SuperPoint(weights=sp_weights, official_coordinates=True, detection_threshold=0.5)
    kp, sc = ex._detect(s.clone(), (424, 640))
    assert kp.tolist() == [[100.0, 100.0], [300.0, 200.0]]  # row-major order when under the budget
    ex1 = SuperPoint(weights=sp_weights, official_coordinates=True, detection_threshold=0.5, max_keypoints=1)
    kp, sc = ex1._detect(s.clone(), (424, 640))
    assert kp.tolist() == [[300.0, 200.0]] and sc.tolist() == [pytest.approx(0.7)]


def test_weights_required(sp_weights):
    with pytest.raises(ValueError, match="not shipped"):
        SuperPoint()
    with pytest.raises(ValueError, match="download=True"):
        SuperPoint(weights="https://example.invalid/superpoint_v1.pth")
    with pytest.raises(ValueError, match="junction_sampling"):
        SuperPoint(weights=sp_weights, junction_sampling="nearest")


def test_official_bounds_for_extra_points(sp_official):
    image = torch.rand(1, 40, 56)
    h, w = image.shape[-2:]
    _, e = sp_official.extract(image, torch.tensor([[0.0, 0.0], [float(w), float(h)]]))
    assert e.shape == (2, 256)
    with pytest.raises(ValueError, match="outside the image"):
        sp_official.extract(image, torch.tensor([[-0.1, 0.0]]))


def test_samplers_validate():
    with pytest.raises(ValueError, match=r"\[1, D, h, w\]"):
        sample_descriptors_corner(torch.zeros(2, 4, 3, 3), torch.zeros(1, 2))
    with pytest.raises(ValueError, match=r"\[M, 2\]"):
        sample_descriptors_legacy(torch.zeros(1, 4, 3, 3), torch.zeros(1, 3))
