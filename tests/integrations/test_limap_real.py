"""LIMAP 2's own code (PyPI ``pylimap``) with ``register()``: its ``line_detection`` (LSD) and
``line_matching`` on the demo pair (downscaled to 511x341, so that LSD's 0.8 sub-sampling grid maps onto
itself under a 180-degree rotation), with LIMAP's ``@typechecked`` checks active; the matches equal
``Pipeline.match`` on the same segments. The pixel offset of LIMAP's LSD segments is measured on an image
and its exact rotation."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("limap", reason="pylimap (LIMAP 2) is not installed: pip install 'lightgluestick[limap]'")
pytest.importorskip("pytlsd", reason="LIMAP's lsd detector needs pytlsd: pip install 'lightgluestick[pytlsd]'")
typeguard = pytest.importorskip("typeguard")
cv2 = pytest.importorskip("cv2")

import limap.image.line as limap_line  # noqa: E402
import limap.util.io as limapio  # noqa: E402
from limap.image.line import line_ops, register_detector, register_matcher  # noqa: E402
from limap.image.line.LSD import LSDDetector  # noqa: E402

from lightgluestick import Pipeline  # noqa: E402
from lightgluestick.integrations import limap as lgs_limap  # noqa: E402
from lightgluestick.integrations.common import match_with_segments  # noqa: E402

FE = dict(max_keypoints=256, device="cpu")
SIZE = (511, 341)  # (W, H): W - 1 and H - 1 are multiples of 5, LSD's sub-sampling step at scale 0.8 is 5/4


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def pair(data_dir, tmp_path_factory):
    d = data_dir / "demo_pair"
    if not (d / "DSC_0410.JPG").is_file():
        pytest.skip("demo_pair not present")
    out = tmp_path_factory.mktemp("limap_pair")
    paths = {}
    for i, name in enumerate(("DSC_0410.JPG", "DSC_0411.JPG")):
        img = cv2.resize(cv2.imread(str(d / name)), SIZE, interpolation=cv2.INTER_AREA)
        paths[i] = out / f"im{i}.png"  # PNG: every reader decodes the same pixels
        cv2.imwrite(str(paths[i]), img)
    return paths


@pytest.fixture
def registered():
    lgs_limap.register(**FE)
    yield
    lgs_limap.unregister()


def test_register_adds_lightgluestick_to_every_getter_and_unregister_restores():
    orig_ext, orig_match = register_detector.get_extractor, register_matcher.get_matcher
    holders = [register_detector, register_matcher, line_ops, limap_line]
    assert all(getattr(m, "get_extractor", orig_ext) is orig_ext for m in holders)
    lgs_limap.register(**FE)
    lgs_limap.register(**FE)  # again: still one wrapper around LIMAP's own functions
    try:
        for m in holders:  # every module that holds the getters by name
            if hasattr(m, "get_extractor"):
                assert m.get_extractor is not orig_ext and m.get_extractor._lightgluestick_wraps is orig_ext
            if hasattr(m, "get_matcher"):
                assert m.get_matcher is not orig_match and m.get_matcher._lightgluestick_wraps is orig_match
        ex = limap_line.get_extractor("lightgluestick", register_detector.ExtractorOptions())
        assert isinstance(ex, lgs_limap.LightGlueStickExtractor) and ex.max_num_2d_segs == 3000
        m = line_ops.get_matcher("lightgluestick", register_matcher.MatcherOptions(), ex)
        assert isinstance(m, lgs_limap.LightGlueStickLineMatcher) and m.topk == 0 and m.n_jobs == 1
        # LIMAP's other names still reach LIMAP's functions (which raise this for an unknown name)
        with pytest.raises(NotImplementedError):
            line_ops.get_extractor("no-such-method", register_detector.ExtractorOptions())
        with pytest.raises(NotImplementedError):
            line_ops.get_matcher("no-such-method", register_matcher.MatcherOptions(), ex)
        with pytest.raises(ValueError, match="needs the extractor"):
            line_ops.get_matcher("lightgluestick", register_matcher.MatcherOptions(), object())
    finally:
        lgs_limap.unregister()
    assert all(getattr(m, "get_extractor", orig_ext) is orig_ext for m in holders)
    assert all(getattr(m, "get_matcher", orig_match) is orig_match for m in holders)
    with pytest.raises(ValueError):  # the front-end options are checked by register itself
        lgs_limap.register(max_keypoints=-5)
    assert line_ops.get_extractor is orig_ext


def test_lsd_pixel_offset_measured_on_an_exactly_rotated_image(pair, tmp_path):
    """LIMAP's LSD detector on an image and on its 180-degree rotation: a segment at x (package convention)
    comes back at x + o and at (W - 1 - x) + o, so the two midpoints add up to (W - 1, H - 1) + 2 o."""
    img = cv2.imread(str(pair[0]))
    cv2.imwrite(str(tmp_path / "rot.png"), img[::-1, ::-1])
    det = LSDDetector()
    a = det.detect(pair[0])[:, :4].reshape(-1, 2, 2)
    b = det.detect(tmp_path / "rot.png")[:, :4].reshape(-1, 2, 2)
    h, w = img.shape[:2]
    total = a.mean(1)[:, None, :] + b.mean(1)[None, :, :] - np.array([w - 1.0, h - 1.0])
    j = np.linalg.norm(total, axis=2).argmin(1)
    s = total[np.arange(len(a)), j]
    long_ = np.linalg.norm(a[:, 1] - a[:, 0], axis=1) > 20
    ok = long_ & (np.linalg.norm(s, axis=1) < 3.0)  # counterparts found without assuming the offset
    assert ok.sum() > 100
    offset = np.median(s[ok] / 2, axis=0)
    np.testing.assert_allclose(offset, [lgs_limap.LSD_PIXEL_OFFSET] * 2, atol=0.02)
    assert lgs_limap.LSD_PIXEL_OFFSET == pytest.approx(0.625)


def test_limap_line_detection_and_matching_with_register(pair, registered, tmp_path):
    """LIMAP's own line_ops with method 'lightgluestick': typeguard on, non-empty matches in LIMAP's file
    format, equal to Pipeline.match on the same segments (in our convention: minus the LSD offset)."""
    from limap.image.line import LineDetectionOptions, LineMatcherOptions, line_detection, line_matching

    with pytest.raises(typeguard.TypeCheckError):  # LIMAP's checks are live: a str folder is refused
        line_matching(str(tmp_path), tmp_path, {0: [1]}, LineDetectionOptions(), LineMatcherOptions())
    out = tmp_path / "limap"
    det = LineDetectionOptions(skip_exists=False, detector_method="lsd", extractor_method="lightgluestick")
    segs, descinfo_folder = line_detection(pair, out, det)
    assert isinstance(descinfo_folder, Path) and descinfo_folder == out / "lsd" / "descinfos" / "lightgluestick"
    assert segs[0].shape[1] == 4 and len(segs[0]) > 200 and len(segs[1]) > 200  # read back from LIMAP's text files
    mopts = LineMatcherOptions(skip_exists=False, method="lightgluestick")
    folder = line_matching(descinfo_folder, out, {0: [1], 1: [0]}, det, mopts)
    assert folder == out / "lsd" / "feats_lightgluestick" / "lightgluestick_n20_top0"
    m01 = limapio.read_npy(folder / "matches_0.npy").item()[1]  # LIMAP's own reader
    m10 = lgs_limap.read_matches_npy(folder / "matches_1.npy")[0]
    assert m01.dtype == np.int64 and m01.shape[1] == 2 and len(m01) > 50
    assert m01[:, 0].max() < len(segs[0]) and m01[:, 1].max() < len(segs[1])
    np.testing.assert_array_equal(np.sort(m01[:, ::-1], axis=0), np.sort(m10, axis=0))  # mutual both ways
    ex = lgs_limap.LightGlueStickExtractor(**FE)
    pipe = Pipeline(ex.frontend, lgs_limap.LightGlueStickLineMatcher(ex).net)
    off = lgs_limap.LSD_PIXEL_OFFSET
    ref = match_with_segments(pipe, str(pair[0]), str(pair[1]), segs[0].reshape(-1, 2, 2) - off,
                              segs[1].reshape(-1, 2, 2) - off)
    np.testing.assert_array_equal(m01, ref.line_matches)


def test_folders_are_emptied_unless_skip_exists(pair, registered, tmp_path):
    from limap.image.line import LineDetectionOptions, line_detection

    out = tmp_path / "limap"
    stale = out / "lsd" / "descinfos" / "lightgluestick" / "descinfo_99.npz"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"stale")
    det = LineDetectionOptions(skip_exists=False, detector_method="lsd", extractor_method="lightgluestick")
    _, folder = line_detection({0: pair[0]}, out, det)
    assert sorted(p.name for p in folder.iterdir()) == ["descinfo_0.npz"]  # emptied, as LIMAP's modules do
    before = (folder / "descinfo_0.npz").stat().st_mtime_ns
    det.skip_exists = True
    _, folder = line_detection({0: pair[0], 1: pair[1]}, out, det)
    assert (folder / "descinfo_0.npz").stat().st_mtime_ns == before  # kept
    assert (folder / "descinfo_1.npz").is_file()
    # a folder that holds an input image is refused, not deleted
    ex = lgs_limap.LightGlueStickExtractor(**FE)
    inside = ex.get_descinfo_folder(tmp_path / "o2")
    inside.mkdir(parents=True)
    img = inside / "im.png"
    img.write_bytes(pair[0].read_bytes())
    with pytest.raises(ValueError, match="holds the input"):
        ex.extract_all_images(tmp_path / "o2", {0: img}, {0: np.zeros((0, 4))})
    assert img.is_file()


def test_limap_1x_is_detected_not_assumed(monkeypatch, tmp_path):
    """A LIMAP with limap.line2d and no limap.image.line (the 1.x layout) is refused with a message."""
    fake = tmp_path / "fake"
    (fake / "limap" / "line2d").mkdir(parents=True)
    (fake / "limap" / "__init__.py").write_text("")
    (fake / "limap" / "line2d" / "__init__.py").write_text("")
    saved = {k: v for k, v in sys.modules.items() if k == "limap" or k.startswith("limap.")}
    for k in saved:
        del sys.modules[k]
    monkeypatch.syspath_prepend(str(fake))
    try:
        with pytest.raises(ImportError, match=r"LIMAP 1\.x"):
            lgs_limap.register(**FE)
    finally:
        for k in [k for k in sys.modules if k == "limap" or k.startswith("limap.")]:
            del sys.modules[k]
        sys.modules.update(saved)
    assert os.path.dirname(sys.modules["limap"].__file__) != str(fake / "limap")
