"""The Extractor interface, for every extractor, on a real image (Oxford graf img1, 320 x 256)."""

from __future__ import annotations

import pytest
import torch

from lightgluestick.features import ALIKED, DISK, Extractor, SuperPoint, extractor
from lightgluestick.types import Features


@pytest.fixture(scope="module")
def extracted(any_extractor, graf):
    feats, _ = any_extractor.extract(graf)
    return any_extractor, feats


def test_detect_and_describe(extracted, graf):
    ex, f = extracted
    h, w = graf.shape[-2:]
    n = len(f)
    assert isinstance(f, Features)
    assert f.image_size == (w, h)
    assert n > 50, f"{ex.name} found only {n} keypoints on graf"
    assert f.keypoints.shape == (n, 2) and f.scores.shape == (n,) and f.descriptors.shape == (n, ex.descriptor_dim)
    assert f.keypoints.dtype == f.scores.dtype == f.descriptors.dtype == torch.float32
    for t in (f.keypoints, f.scores, f.descriptors):
        assert torch.isfinite(t).all()
    # inside the image, package convention: pixel centres span [0, W-1] x [0, H-1]
    assert (f.keypoints >= 0).all()
    assert (f.keypoints[:, 0] <= w - 1).all() and (f.keypoints[:, 1] <= h - 1).all()
    torch.testing.assert_close(f.descriptors.norm(dim=1), torch.ones(n), atol=1e-5, rtol=0)
    assert (f.scores[:-1] >= f.scores[1:]).all(), "scores must be sorted, descending"
    assert n <= 2048
    # no duplicate keypoints
    assert torch.unique(f.keypoints, dim=0).shape[0] == n


def test_junction_descriptors_equal_own_descriptors(extracted, graf):
    """Extra points at the keypoints' own positions get the keypoints' descriptors, in the same pass;
    each extra descriptor depends on its own position only."""
    ex, f = extracted
    h, w = graf.shape[-2:]
    n = len(f)
    g = torch.Generator().manual_seed(0)
    rnd = torch.rand(40, 2, generator=g) * torch.tensor([w - 1.0, h - 1.0])
    rnd[0] = torch.tensor([-0.5, -0.5])  # the image corners are accepted
    rnd[1] = torch.tensor([w - 0.5, h - 0.5])
    f2, extra = ex.extract(graf, torch.cat([f.keypoints, rnd]))
    assert extra.shape == (n + 40, ex.descriptor_dim)
    torch.testing.assert_close(extra[:n], f.descriptors, atol=1e-5, rtol=0)
    # describing extra points does not change the detections
    assert torch.equal(f2.keypoints, f.keypoints) and torch.equal(f2.scores, f.scores)
    torch.testing.assert_close(f2.descriptors, f.descriptors, atol=1e-6, rtol=0)
    assert torch.isfinite(extra).all()
    torch.testing.assert_close(extra.norm(dim=1), torch.ones(n + 40), atol=1e-5, rtol=0)
    # describe() on a subset: the same rows
    torch.testing.assert_close(ex.describe(graf, rnd[5:12]), extra[n + 5 : n + 12], atol=1e-5, rtol=0)


def test_zero_extra_points(any_extractor, graf):
    small = graf[:, :64, :80]
    f, empty = any_extractor.extract(small, torch.zeros(0, 2))
    assert empty.shape == (0, any_extractor.descriptor_dim)
    assert any_extractor.extract(small)[1] is None
    # a featureless image: consistent (possibly empty) outputs
    flat, e = any_extractor.extract(torch.full((1, 48, 64), 0.5), torch.tensor([[3.0, 4.0]]))
    n = len(flat)
    assert flat.keypoints.shape == (n, 2) and flat.scores.shape == (n,)
    assert flat.descriptors.shape == (n, any_extractor.descriptor_dim) and e.shape == (1, any_extractor.descriptor_dim)
    assert torch.isfinite(e).all()


def test_gray_batched_and_inputs_untouched(extracted, graf):
    ex, f = extracted
    gray = (0.299 * graf[0] + 0.587 * graf[1] + 0.114 * graf[2])[None].clamp(0, 1)
    rgb_b = graf[None].clone()
    pts = torch.tensor([[10.0, 20.0], [100.5, 50.25]])
    before = (gray.clone(), rgb_b.clone(), pts.clone())
    f_gray, e_gray = ex.extract(gray, pts)
    f_b, _ = ex.extract(rgb_b)
    assert torch.equal(gray, before[0]) and torch.equal(rgb_b, before[1]) and torch.equal(pts, before[2])
    assert len(f_gray) > 50 and e_gray.shape == (2, ex.descriptor_dim)
    assert torch.equal(f_b.keypoints, f.keypoints) and torch.equal(f_b.descriptors, f.descriptors)


def test_max_keypoints_keeps_the_strongest(extracted, graf):
    """With a budget k: exactly k keypoints, sorted, the strongest of the run without budget."""
    ex, full = extracted
    kw = dict(detection_threshold=ex.detection_threshold) if isinstance(ex, ALIKED) else {}
    k = 25
    small = extractor(ex.name, weights=ex.weights_path, max_keypoints=k, **kw)
    f, _ = small.extract(graf)
    assert len(full) > k and len(f) == k
    assert (f.scores[:-1] >= f.scores[1:]).all()
    if isinstance(ex, ALIKED):
        # ALIKED ranks the maxima by the score map at the integer maximum, then refines them and
        # scores them at the refined position: the kept ones are a subset of the full run, and strong
        dist = torch.cdist(f.keypoints.double(), full.keypoints.double(), compute_mode="donot_use_mm_for_euclid_dist")
        assert (dist.min(1).values < 1e-4).all()
        assert f.scores.min() >= full.scores[3 * k]
    else:
        torch.testing.assert_close(f.scores, full.scores[:k], atol=0, rtol=0)


@pytest.mark.parametrize(
    "bad, exc, msg",
    [
        (lambda x: x.numpy(), TypeError, "torch.Tensor"),
        (lambda x: (x * 255).to(torch.uint8), TypeError, "float"),
        (lambda x: x[0], ValueError, r"\[C, H, W\]"),
        (lambda x: x[None, None], ValueError, r"\[C, H, W\]"),
        (lambda x: torch.cat([x[None], x[None]]), ValueError, "batch size"),
        (lambda x: x[:2], ValueError, "channels"),
        (lambda x: x[:, :0], ValueError, "empty"),
        (lambda x: x[:, :5, :5], ValueError, "too small"),
        (lambda x: x.clone().index_put_((torch.tensor([0]), torch.tensor([3]), torch.tensor([4])), torch.tensor(float("nan"))), ValueError, "NaN"),
        (lambda x: x * 255, ValueError, r"\[0, 1\]"),
    ],
)
def test_bad_images(any_extractor, graf, bad, exc, msg):
    with pytest.raises(exc, match=msg):
        any_extractor.extract(bad(graf))


@pytest.mark.parametrize(
    "pts, exc, msg",
    [
        (torch.zeros(3, 3), ValueError, r"\[M, 2\]"),
        (torch.zeros(2), ValueError, r"\[M, 2\]"),
        (torch.zeros(3, 2, dtype=torch.long), TypeError, "float"),
        (torch.tensor([[1.0, float("nan")]]), ValueError, "NaN"),
        (torch.tensor([[1.0, 2.0], [-0.6, 3.0]]), ValueError, "outside the image"),
        (torch.tensor([[320.0, 2.0]]), ValueError, "outside the image"),
        (torch.tensor([[3.0, 255.6]]), ValueError, "outside the image"),
        ([[1.0, 2.0]], TypeError, "torch.Tensor"),
    ],
)
def test_bad_points(any_extractor, graf, pts, exc, msg):
    with pytest.raises(exc, match=msg):
        any_extractor.extract(graf, pts)
    if isinstance(pts, torch.Tensor) and pts.dim() == 2 and pts.shape[1] == 2:
        with pytest.raises(exc, match=msg):
            any_extractor.describe(graf, pts)


def test_factory(make_extractor):
    ex = extractor()  # the default: ALIKED with packaged weights
    assert isinstance(ex, ALIKED) and isinstance(ex, Extractor)
    assert ex.descriptor_dim == 128 and ex.max_keypoints == 2048 and not ex.training
    assert isinstance(extractor("ALIKED", max_keypoints=None), ALIKED)
    ex.train()
    assert not ex.training and not ex.net.training, "extractors stay frozen"
    with pytest.raises(ValueError, match="unknown extractor"):
        extractor("sift")
    with pytest.raises(ValueError, match="unexpected keyword"):
        extractor("aliked", no_such_option=3)
    with pytest.raises(ValueError, match="not shipped"):
        extractor("superpoint")
    d = make_extractor("disk")
    assert isinstance(d, DISK) and d.descriptor_dim == 128
    sp = make_extractor("superpoint")
    assert isinstance(sp, SuperPoint) and sp.descriptor_dim == 256


def test_weights_that_do_not_fit(sp_weights, tmp_path):
    with pytest.raises(ValueError, match="does not fit"):
        ALIKED(weights=sp_weights)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read weights"):
        SuperPoint(weights=junk)
