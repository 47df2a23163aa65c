"""LSD and wireframe parity with the official front-end fixture (../shared/fixtures/frontend_parity)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from lightgluestick.lines import LineDetector, build_wireframe
from lightgluestick.types import Features, Lines

HAS_PYTLSD = importlib.util.find_spec("pytlsd") is not None


@pytest.fixture(scope="module", params=[0, 1])
def frontend(request, fixtures_dir):
    path = fixtures_dir / "frontend_parity" / f"frontend_image{request.param}.pt"
    if not path.exists():
        pytest.skip(f"fixture missing: {path}")
    return torch.load(path, map_location="cpu", weights_only=False)


def corner_sampler(dense: torch.Tensor, stride: int):
    """Junction descriptors, the official corner convention (docs/reference.md §5.1 item 6)."""
    try:
        from lightgluestick.features.superpoint import sample_descriptors_corner  # noqa: PLC0415
    except ImportError:
        sample_descriptors_corner = None
    if sample_descriptors_corner is not None:
        return lambda pts: sample_descriptors_corner(dense, pts, stride)

    def sample(pts: torch.Tensor) -> torch.Tensor:
        _, c, h, w = dense.shape
        grid = pts / (pts.new_tensor([w, h]) * stride) * 2 - 1
        out = torch.nn.functional.grid_sample(dense, grid.view(1, 1, -1, 2), mode="bilinear", align_corners=False)
        return torch.nn.functional.normalize(out.reshape(1, c, -1), p=2, dim=1)[0].T

    return sample


def assert_topk_equal_up_to_ties(lines: torch.Tensor, scores: torch.Tensor, ref_lines, ref_scores, raw):
    """Equal scores in the same order; for each score value, the same set of lines, except for the
    last value (rank k) where both choices must be among the raw candidates with that score."""
    assert torch.equal(scores, ref_scores)
    values = torch.unique(scores)
    for v in values:
        a = lines[scores == v].reshape(-1, 4).numpy()
        b = ref_lines[ref_scores == v].reshape(-1, 4).numpy()
        if v == scores[-1]:
            cand = {tuple(r) for r in raw[:, :4]}
            assert {tuple(r) for r in a} <= cand and {tuple(r) for r in b} <= cand and len(a) == len(b)
        else:
            assert sorted(map(tuple, a)) == sorted(map(tuple, b))


@pytest.mark.skipif(not HAS_PYTLSD, reason="pytlsd (optional extra, AGPL inside) is not installed")
def test_pytlsd_parity(frontend):
    img = frontend["lsd_input_uint8"].numpy()
    det = LineDetector("pytlsd", max_lines=250, min_length=15, official_coordinates=True)
    raw = det.detect_raw(img)
    assert np.array_equal(raw, frontend["lsd_raw_segments"].numpy())
    # float tensor input as the official pipeline gets it: v / 255 in float64, stored float32
    image = torch.tensor(frontend["image_uint8"].numpy() / 255.0, dtype=torch.float)
    lines = det(image)
    assert_topk_equal_up_to_ties(lines.segments, lines.scores, frontend["lsd_lines"][0],
                                 frontend["lsd_line_scores"][0], raw)
    # the package convention is the raw output - 0.5 / scale (0.625 px), same selection up to ties
    ours = LineDetector("pytlsd", clip=False)(img)
    d = (ours.segments[None] + 0.625 - lines.segments[:, None]).abs().flatten(2).amax(-1)
    assert len(ours) == 250 and int((d.amin(1) < 1e-4).sum()) >= 250 - 6


def make_inputs(fx, keypoint_shift=0.0):
    h, w = fx["image_uint8"].shape
    lines = Lines(fx["lsd_lines"][0].clone(), fx["lsd_line_scores"][0].clone(), (w, h))
    feats = Features(fx["sp_keypoints"][0] - keypoint_shift, fx["sp_keypoint_scores"][0].clone(),
                     fx["sp_descriptors"][0].clone(), (w, h))
    dense = fx["sp_dense_descriptors"]
    stride = h // dense.shape[2]  # LGS wireframe.py#L183
    return lines, feats, corner_sampler(dense, stride)


def test_wireframe_parity(frontend):
    lines, feats, describe = make_inputs(frontend)
    ref = frontend["wireframe"]
    wf = build_wireframe(feats, lines, describe, radius=3.0)
    assert wf.num_junctions == int(ref["num_junctions"][0])
    assert torch.equal(wf.nodes, ref["keypoints"][0])
    assert torch.equal(wf.node_scores, ref["keypoint_scores"][0])
    assert torch.allclose(wf.node_descriptors, ref["descriptors"][0], atol=1e-6)
    assert torch.equal(wf.lines, ref["lines"][0])
    assert torch.equal(wf.line_scores, ref["line_scores"][0])
    assert torch.equal(wf.lines_junc_idx, ref["lines_junc_idx"][0])
    assert torch.equal(wf.orig_lines, ref["orig_lines"][0])
    assert torch.equal(wf.extras["keypoint_removed"], frontend["sp_keypoint_removed"][0])
    assert torch.equal(wf.keypoint_index, torch.nonzero(~frontend["sp_keypoint_removed"][0]).reshape(-1))
    # pl_associativity follows from lines_junc_idx (identity + junction pairs)
    n = wf.num_nodes
    assoc = torch.eye(n, dtype=torch.bool)
    assoc[wf.lines_junc_idx[:, 0], wf.lines_junc_idx[:, 1]] = True
    assoc[wf.lines_junc_idx[:, 1], wf.lines_junc_idx[:, 0]] = True
    assert torch.equal(assoc, ref["pl_associativity_sparse"][0].to_dense())


def test_wireframe_parity_with_removal_points(frontend):
    """Keypoints in the package convention (official - 0.5), removal measured on the official ones."""
    lines, feats, describe = make_inputs(frontend, keypoint_shift=0.5)
    official = frontend["sp_keypoints"][0]
    wf = build_wireframe(feats, lines, describe, keypoint_removal_points=official)
    ref = frontend["wireframe"]
    j = wf.num_junctions
    assert torch.equal(wf.extras["keypoint_removed"], frontend["sp_keypoint_removed"][0])
    assert torch.equal(wf.nodes[:j], ref["keypoints"][0][:j])
    assert torch.equal(wf.nodes[j:] + 0.5, ref["keypoints"][0][j:])
    # measuring on the shifted keypoints instead removes a different set
    other = build_wireframe(feats, lines, describe)
    assert not torch.equal(other.extras["keypoint_removed"], frontend["sp_keypoint_removed"][0])
