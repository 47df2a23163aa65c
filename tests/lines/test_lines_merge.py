"""Endpoint merging and wireframe assembly on hand-made cases (docs/reference.md §5.1 items 1-8)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lightgluestick.lines import Junctions, assemble_wireframe, build_wireframe, merge_endpoints, single_linkage_labels
from lightgluestick.types import Features, Lines


def mk_lines(segs, scores=None, size=(100, 100)):
    segs = torch.tensor(segs, dtype=torch.float32).reshape(-1, 2, 2)
    if scores is None:
        scores = torch.arange(len(segs), 0, -1, dtype=torch.float32)
    return Lines(segs, torch.as_tensor(scores, dtype=torch.float32), size)


def mk_features(kps, dim=4, size=(100, 100)):
    kps = torch.tensor(kps, dtype=torch.float32).reshape(-1, 2)
    n = len(kps)
    desc = torch.nn.functional.normalize(torch.arange(n * dim, dtype=torch.float32).reshape(n, dim) + 1, dim=1)
    return Features(kps, torch.linspace(1.0, 0.5, n) if n else torch.zeros(0), desc, size)


def reference_labels(points: np.ndarray, radius: float) -> np.ndarray:
    """DBSCAN(min_samples=1) as written in its definition: flood fill in point order."""
    n = len(points)
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    labels = -np.ones(n, dtype=np.int64)
    cur = 0
    for i in range(n):
        if labels[i] >= 0:
            continue
        stack = [i]
        labels[i] = cur
        while stack:
            j = stack.pop()
            for k in np.nonzero(d[j] <= radius)[0]:
                if labels[k] < 0:
                    labels[k] = cur
                    stack.append(k)
        cur += 1
    return labels


def test_chain_is_one_cluster_single_linkage():
    # endpoints (10,10) -(2.5)- (12.5,10) -(2.5)- (15,10): ends 5 px apart, still one cluster
    lines = mk_lines([[[10, 10], [10, 40]], [[12.5, 10], [40, 10]], [[15, 10], [15, 60]]])
    j = merge_endpoints(lines, 3.0)
    assert j.lines_junc_idx.tolist() == [[0, 1], [0, 2], [0, 3]]
    assert len(j) == 4
    assert torch.allclose(j.junctions[0], torch.tensor([12.5, 10.0]))
    # junction score = mean of the normalised scores of its members (3, 2, 1) / (3 + 1e-8)
    assert torch.allclose(j.junction_scores[0], torch.tensor(2.0 / 3.0))
    assert torch.allclose(j.junction_scores[1:], torch.tensor([1.0, 2 / 3, 1 / 3]))
    # snapped lines go through the junctions
    assert torch.equal(j.snapped, j.junctions[j.lines_junc_idx])


def test_triple_junction_and_shared_endpoint():
    lines = mk_lines([
        [[50, 50], [80, 50]],
        [[51, 51], [50, 80]],
        [[49, 50.5], [20, 20]],
        [[80, 50], [80, 90]],  # shares (80, 50) exactly with line 0
    ])
    j = merge_endpoints(lines, 3.0)
    assert j.lines_junc_idx.tolist() == [[0, 1], [0, 2], [0, 3], [1, 4]]
    assert torch.allclose(j.junctions[0], torch.tensor([50.0, 50.5]))
    assert torch.equal(j.junctions[1], torch.tensor([80.0, 50.0]))
    assert len(j) == 5


def test_radius_is_inclusive_and_separates():
    # exactly 3.0 apart: linked (<= eps); 3.01 apart: not
    j = merge_endpoints(mk_lines([[[0, 0], [0, 50]], [[3, 0], [60, 0]]]), 3.0)
    assert j.lines_junc_idx.tolist() == [[0, 1], [0, 2]]
    j = merge_endpoints(mk_lines([[[0, 0], [0, 50]], [[3.01, 0], [60, 0]]]), 3.0)
    assert j.lines_junc_idx.tolist() == [[0, 1], [2, 3]]


def test_short_line_both_ends_merge():
    j = merge_endpoints(mk_lines([[[10, 10], [12, 11]], [[30, 30], [60, 60]]]), 3.0)
    assert j.lines_junc_idx[0, 0] == j.lines_junc_idx[0, 1] == 0
    assert torch.allclose(j.snapped[0], torch.tensor([[11.0, 10.5], [11.0, 10.5]]))
    assert j.lines_junc_idx[1].tolist() == [1, 2]


def test_first_appearance_order():
    # the 2nd endpoint of line 0 is linked to the 1st endpoint of line 2 and the 2nd of line 1
    lines = mk_lines([[[0, 0], [50, 50]], [[90, 90], [51, 50]], [[50, 51], [0, 90]]])
    j = merge_endpoints(lines, 3.0)
    assert j.lines_junc_idx.tolist() == [[0, 1], [2, 1], [1, 3]]


def test_matches_reference_dbscan_on_random_points():
    g = torch.Generator().manual_seed(0)
    segs = torch.rand(150, 2, 2, generator=g) * 60  # dense: many chains
    lines = Lines(segs, torch.rand(150, generator=g), (60, 60))
    j = merge_endpoints(lines, 3.0)
    ref = reference_labels(segs.reshape(-1, 2).double().numpy(), 3.0)
    assert np.array_equal(j.lines_junc_idx.reshape(-1).numpy(), ref)
    assert len(j) == ref.max() + 1 and len(j) < 300  # merging happened
    # means per cluster
    pts = segs.reshape(-1, 2)
    for c in (0, int(ref.max())):
        assert torch.allclose(j.junctions[c], pts[torch.from_numpy(ref == c)].mean(0), atol=1e-5)
    assert torch.equal(single_linkage_labels(pts, 3.0), torch.from_numpy(ref))


def test_zero_and_one_line():
    j = merge_endpoints(mk_lines(np.zeros((0, 2, 2)), []), 3.0)
    assert len(j) == 0 and j.lines_junc_idx.shape == (0, 2) and j.snapped.shape == (0, 2, 2)
    assert j.lines_junc_idx.dtype == torch.int64
    j = merge_endpoints(mk_lines([[[1, 2], [30, 40]]], [5.0]), 3.0)
    assert j.lines_junc_idx.tolist() == [[0, 1]]
    assert torch.equal(j.junctions, torch.tensor([[1.0, 2.0], [30.0, 40.0]]))
    assert torch.allclose(j.line_scores, torch.tensor([1.0]))


def test_inputs_not_modified():
    lines = mk_lines([[[10, 10], [12, 11]], [[11, 11], [60, 60]]], [4.0, 2.0])
    feats = mk_features([[11, 12], [70, 70]])
    before = [t.clone() for t in (lines.segments, lines.scores, feats.keypoints, feats.scores, feats.descriptors)]
    wf = build_wireframe(feats, lines, lambda p: torch.nn.functional.normalize(torch.ones(len(p), 4), dim=1))
    after = (lines.segments, lines.scores, feats.keypoints, feats.scores, feats.descriptors)
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))
    # outputs do not alias the inputs
    wf.orig_lines += 1
    wf.line_scores += 1
    assert torch.equal(lines.segments, before[0]) and torch.equal(lines.scores, before[1])


def test_assemble_removes_keypoints_near_original_endpoints():
    # endpoints (10,10) and (12,10) merge into junction (11,10); keypoint (14.9,10) is 2.9 px from the
    # ORIGINAL endpoint (12,10) → removed; (15.5,10) is 3.5 px away → kept although 4.5 px from the junction.
    lines = mk_lines([[[10, 10], [10, 60]], [[12, 10], [60, 10]]], [2.0, 1.0])
    feats = mk_features([[80, 80], [14.9, 10], [15.5, 10], [13, 10], [40, 40]])
    j = merge_endpoints(lines, 3.0)
    desc = torch.nn.functional.normalize(torch.ones(len(j), 4), dim=1)
    wf = assemble_wireframe(feats, lines, j, desc, 3.0)
    assert wf.extras["keypoint_removed"].tolist() == [False, True, False, True, False]
    assert wf.keypoint_index.tolist() == [0, 2, 4]
    assert wf.num_junctions == 3 and wf.num_nodes == 6
    assert torch.equal(wf.nodes[:3], j.junctions) and torch.equal(wf.nodes[3:], feats.keypoints[[0, 2, 4]])
    assert torch.equal(wf.node_scores, torch.cat([j.junction_scores, feats.scores[[0, 2, 4]]]))
    assert torch.equal(wf.node_descriptors, torch.cat([desc, feats.descriptors[[0, 2, 4]]]))
    assert torch.equal(wf.lines, wf.nodes[wf.lines_junc_idx])
    assert torch.equal(wf.orig_lines, lines.segments) and wf.line_index.tolist() == [0, 1]
    # distance exactly 3: kept (strict <)
    wf = assemble_wireframe(mk_features([[15, 10]]), lines, j, desc, 3.0)
    assert wf.keypoint_index.tolist() == [0]
    # removal measured on other positions (official +0.5 coordinates)
    probe = feats.keypoints.clone()
    probe[1] = torch.tensor([80.0, 20.0])  # far from every endpoint
    probe[4] = torch.tensor([59.0, 10.0])  # 1 px from the endpoint (60, 10)
    wf = assemble_wireframe(feats, lines, j, desc, 3.0, keypoint_removal_points=probe)
    assert wf.extras["keypoint_removed"].tolist() == [False, False, False, True, True]
    assert torch.equal(wf.nodes[3:], feats.keypoints[[0, 1, 2]])  # nodes keep the features' coordinates


def test_zero_lines_and_zero_keypoints():
    feats = mk_features([[5, 5], [7, 7]])
    empty = mk_lines(np.zeros((0, 2, 2)), [])
    calls = []
    wf = build_wireframe(feats, empty, lambda p: calls.append(p) or torch.zeros(len(p), 4))
    assert calls == []  # describe not called without junctions
    assert wf.num_junctions == 0 and wf.num_lines == 0 and torch.equal(wf.nodes, feats.keypoints)
    assert wf.lines_junc_idx.shape == (0, 2) and wf.node_descriptors.shape == (2, 4)
    no_kp = mk_features(np.zeros((0, 2)))
    lines = mk_lines([[[1, 2], [30, 40]]])
    wf = build_wireframe(no_kp, lines, lambda p: torch.ones(len(p), 4))
    assert wf.num_nodes == 2 and wf.num_junctions == 2 and wf.keypoint_index.shape == (0,)
    wf = build_wireframe(no_kp, empty, lambda p: torch.ones(len(p), 4))
    assert wf.num_nodes == 0 and wf.node_descriptors.shape == (0, 4)


def test_validation_errors():
    lines = mk_lines([[[1, 2], [30, 40]]])
    feats = mk_features([[5, 5]])
    with pytest.raises(TypeError, match="Lines"):
        merge_endpoints(lines.segments)
    with pytest.raises(ValueError, match="radius"):
        merge_endpoints(lines, -1.0)
    with pytest.raises(ValueError, match="NaN"):
        merge_endpoints(mk_lines([[[1, float("nan")], [3, 4]]]))
    with pytest.raises(ValueError, match=r"\[L, 2, 2\]"):
        merge_endpoints(Lines(torch.zeros(2, 4), torch.zeros(2), (10, 10)))
    j = merge_endpoints(lines)
    with pytest.raises(ValueError, match="junction_descriptors"):
        assemble_wireframe(feats, lines, j, torch.zeros(2, 3))
    with pytest.raises(ValueError, match="made from"):
        assemble_wireframe(feats, mk_lines([[[1, 2], [30, 40]], [[50, 50], [60, 60]]]), j, torch.zeros(2, 4))
    with pytest.raises(ValueError, match="image_size"):
        assemble_wireframe(mk_features([[5, 5]], size=(50, 50)), lines, j, torch.zeros(2, 4))
    with pytest.raises(ValueError, match="keypoint_removal_points"):
        assemble_wireframe(feats, lines, j, torch.zeros(2, 4), keypoint_removal_points=torch.zeros(3, 2))
    with pytest.raises(TypeError, match="describe"):
        build_wireframe(feats, lines, None)
    with pytest.raises(ValueError, match="junction_descriptors"):
        build_wireframe(feats, lines, lambda p: torch.zeros(len(p), 7))
    assert isinstance(j, Junctions)
