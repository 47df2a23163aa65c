"""The official front-end through Pipeline(features="superpoint", lines="pytlsd") reproduces the
matcher input of the official TwoViewPipeline (fixture case_realistic, random weights)."""

import pytest
import torch

pytest.importorskip("pytlsd", reason="pytlsd extra not installed (pip install lightgluestick[pytlsd])")

from _parity import assert_same_point_set, match_point_sets

from lightgluestick import Pipeline


@pytest.mark.slow
def test_official_frontend_reproduces_case_realistic(fixtures_dir):
    sp = fixtures_dir / "frontend_parity"
    lg = fixtures_dir / "lightgluestick_parity"
    pipe = Pipeline(features="superpoint", superpoint_weights=sp / "superpoint_weights.pt",
                    weights=lg / "weights.pt", lines="pytlsd", max_keypoints=1024, device="cpu")
    case = torch.load(lg / "case_realistic.pt", map_location="cpu", weights_only=False)
    inp = case["input"]
    # Image 0. Exact on any CPU (tests/_parity.py): the segments, the junctions (means of LSD endpoints)
    # and lines_junc_idx. SuperPoint keypoints: a matched set (on an AVX2-only CPU 3 pairs of keypoints
    # whose scores tie come out in swapped order), with their scores and descriptors.
    wf0 = pipe.extract(sp / "image0.png")
    nj = int(inp["num_junctions0"][0])
    assert wf0.num_junctions == nj
    assert torch.equal(wf0.nodes[:nj], inp["keypoints0"][0][:nj])
    assert torch.equal(wf0.lines, inp["lines0"][0])
    assert torch.equal(wf0.lines_junc_idx, inp["lines_junc_idx0"][0])
    torch.testing.assert_close(wf0.node_descriptors[:nj], inp["descriptors0"][0][:nj], atol=1e-5, rtol=0)
    assert_same_point_set(wf0.nodes[nj:], inp["keypoints0"][0][nj:],
                          wf0.node_scores[nj:], inp["keypoint_scores0"][0][nj:],
                          wf0.node_descriptors[nj:], inp["descriptors0"][0][nj:])
    # Image 1 has exact LSD score ties at rank 250 that numpy's unstable sort breaks differently
    # (docs/reference.md §5.1 addenda): 5 segments differ, their endpoints and the keypoints near them.
    wf1 = pipe.extract(sp / "image1.png")
    k1 = inp["keypoints1"][0]
    assert abs(len(wf1.nodes) - len(k1)) <= 6
    _, found = match_point_sets(wf1.nodes, k1, tol_px=1e-3)
    assert found.float().mean() > 0.95
    out = pipe.match_wireframes(wf0, wf1)
    assert out["matches0"].shape == (1, len(wf0.nodes)) and out["line_matches0"].shape == (1, len(wf0.lines))


def test_official_frontend_needs_superpoint():
    with pytest.raises(ValueError, match="official_frontend"):
        Pipeline(features="aliked", official_frontend=True)


def test_superpoint_needs_weights():
    with pytest.raises(ValueError, match="superpoint_weights"):
        Pipeline(features="superpoint")


def test_official_checkpoint_as_loaded_dict(fixtures_dir):
    """A checkpoint the user loaded (the official .tar needs pickle) is accepted as a dict."""
    sp = fixtures_dir / "frontend_parity"
    ckpt = torch.load(fixtures_dir / "lightgluestick_parity" / "weights.pt", map_location="cpu", weights_only=True)
    pipe = Pipeline(features="superpoint", superpoint_weights=sp / "superpoint_weights.pt", weights=ckpt,
                    lines="pytlsd", max_keypoints=64, device="cpu")
    sd = pipe.matcher.state_dict()
    key = "transformers.0.self_attn.Wqkv.weight"
    assert torch.equal(sd[key], ckpt["model"]["matcher." + key].float())
