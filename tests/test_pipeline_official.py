"""The official front-end through Pipeline(features="superpoint", lines="pytlsd") reproduces the
matcher input of the official TwoViewPipeline (fixture case_realistic, random weights)."""

import pytest
import torch

pytest.importorskip("pytlsd", reason="pytlsd extra not installed (pip install lightgluestick[pytlsd])")

from lightgluestick import Pipeline


@pytest.mark.slow
def test_official_frontend_reproduces_case_realistic(fixtures_dir):
    sp = fixtures_dir / "frontend_parity"
    lg = fixtures_dir / "lightgluestick_parity"
    pipe = Pipeline(features="superpoint", superpoint_weights=sp / "superpoint_weights.pt",
                    weights=lg / "weights.pt", lines="pytlsd", max_keypoints=1024, device="cpu")
    case = torch.load(lg / "case_realistic.pt", map_location="cpu", weights_only=False)
    inp = case["input"]
    wf0 = pipe.extract(sp / "image0.png")
    # image 0 has no score ties at the LSD cut: bitwise the official matcher input
    assert torch.equal(wf0.nodes, inp["keypoints0"][0])
    assert torch.allclose(wf0.node_descriptors, inp["descriptors0"][0], atol=1e-6)
    assert torch.equal(wf0.lines_junc_idx, inp["lines_junc_idx0"][0])
    assert torch.equal(wf0.lines, inp["lines0"][0])
    # image 1 has exact LSD score ties at rank 250 that numpy's unstable sort breaks differently
    # (reference_facts §5.1 addenda): 5 segments differ, their endpoints and the keypoints near them
    wf1 = pipe.extract(sp / "image1.png")
    k1 = inp["keypoints1"][0]
    assert abs(len(wf1.nodes) - len(k1)) <= 6
    d = torch.cdist(wf1.nodes, k1).min(1).values
    assert (d < 1e-4).float().mean() > 0.95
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
