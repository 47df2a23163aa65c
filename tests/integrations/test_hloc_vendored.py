"""hloc's own code (the snapshot in tests/third_party/hloc) on our files, through our matcher shim.

Three Strecha entry-P10 views (640x427, processed at 320 px): ``lightgluestick extract`` writes
``features.h5``; hloc's ``match_features`` with the shim gives the matches ``match-pairs`` writes;
hloc's ``reconstruction.main`` registers every view; ``triangulation.main`` on that model triangulates
points when it estimates the two-view geometries (its default path writes geometries without a
configuration, which some pycolmap 4 releases' triangulator skips: docs/integrations.md). hloc's own SIFT features are refused by the shim,
and hloc's pairs parser takes no ``#`` comments while ours does."""

from __future__ import annotations

import hashlib
import importlib
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pycolmap = pytest.importorskip("pycolmap", reason="the hloc tests need pycolmap (pip install 'lightgluestick[sfm]')")
h5py = pytest.importorskip("h5py")

from lightgluestick.collection import extract_features, match_pairs, names_to_pair  # noqa: E402  (after importorskip)
from lightgluestick.collection.names import read_pairs  # noqa: E402  (after importorskip)
from lightgluestick.integrations.hloc import LightGlueStickHloc, confs, install_hloc_shim  # noqa: E402  (after importorskip)

SNAPSHOT = Path(__file__).resolve().parents[1] / "third_party" / "hloc"
FE = dict(max_keypoints=512, max_lines=100, resize=320, device="cpu")


def test_snapshot_is_the_recorded_one():
    """Every vendored file has the SHA-256 its README records, and nothing else is there."""
    text = (SNAPSHOT / "README.md").read_text()
    rows = [line.split() for line in text.split("```\n", 1)[1].split("```", 1)[0].splitlines() if line.strip()]
    recorded = {name: digest for digest, name in rows}
    files = {str(p.relative_to(SNAPSHOT)) for p in SNAPSHOT.rglob("*") if p.is_file()
             and p.name != "README.md" and "__pycache__" not in p.parts}
    assert files == set(recorded)
    for name, digest in recorded.items():
        assert hashlib.sha256((SNAPSHOT / name).read_bytes()).hexdigest() == digest, name
    assert "Apache License" in (SNAPSHOT / "LICENSE").read_text()[:200]


@pytest.fixture(scope="module")
def hloc(tmp_path_factory):
    """The snapshot's ``hloc`` package, imported from a temporary copy with our shim in ``hloc/matchers/``."""
    root = tmp_path_factory.mktemp("hloc_pkg")
    shutil.copytree(SNAPSHOT / "hloc", root / "hloc", ignore=shutil.ignore_patterns("__pycache__"))
    install_hloc_shim(root / "hloc" / "matchers")
    saved = {k: v for k, v in sys.modules.items() if k == "hloc" or k.startswith("hloc.")}
    for k in saved:
        del sys.modules[k]
    sys.path.insert(0, str(root))
    try:
        mods = {n: importlib.import_module(f"hloc.{n}") for n in
                ("match_features", "reconstruction", "triangulation", "extract_features")}
        mods["parsers"] = importlib.import_module("hloc.utils.parsers")
        assert Path(mods["match_features"].__file__).is_relative_to(root)
        yield mods
    finally:
        sys.path.remove(str(root))
        for k in [k for k in sys.modules if k == "hloc" or k.startswith("hloc.")]:
            del sys.modules[k]
        sys.modules.update(saved)


@pytest.fixture(scope="module")
def scene(data_dir, tmp_path_factory):
    src = data_dir / "line_images" / "images"
    names = sorted(p.name for p in src.glob("*_entry-P10_*.jpg"))[:3]
    if len(names) < 3:
        pytest.skip("line_images entry-P10 views not present")
    d = tmp_path_factory.mktemp("hloc_scene")
    images = d / "images"
    images.mkdir()
    for n in names:
        shutil.copy(src / n, images / n)
    pairs = [(names[i], names[j]) for i in range(3) for j in range(i + 1, 3)]
    (d / "pairs.txt").write_text("".join(f"{a} {b}\n" for a, b in pairs))  # hloc's format: no comments
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        extract_features(images, d / "features.h5", num_workers=0, progress=False, **FE)
        match_pairs(d / "features.h5", d / "pairs.txt", d / "matches.h5", batch_size=1, device="cpu", progress=False)
    finally:
        torch.set_num_threads(n)
    return dict(dir=d, images=images, names=names, pairs=pairs)


@pytest.fixture(scope="module")
def hloc_matches(hloc, scene):
    """hloc's match_features.main with confs['lightgluestick'] (found through the shim by dynamic_load)."""
    d = scene["dir"]
    conf = {**confs["lightgluestick"], "model": {**confs["lightgluestick"]["model"], "device": "cpu"}}
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = hloc["match_features"].main(conf, d / "pairs.txt", features=d / "features.h5",
                                          matches=d / "matches-hloc.h5")
    finally:
        torch.set_num_threads(n)
    return out


def test_match_features_through_the_shim_equals_match_pairs(scene, hloc_matches):
    with h5py.File(hloc_matches, "r") as fh, h5py.File(scene["dir"] / "matches.h5", "r") as fo:
        for a, b in scene["pairs"]:
            key = names_to_pair(a, b)
            got, ref = fh[key]["matches0"][()], fo[key]["matches0"][()]
            assert got.dtype == np.int16  # hloc's writer
            assert (ref > -1).sum() > 30
            np.testing.assert_array_equal(got.astype(np.int64), ref.astype(np.int64))
            np.testing.assert_allclose(fh[key]["matching_scores0"][()].astype(np.float32),
                                       fo[key]["matching_scores0"][()], atol=1e-3)  # float16 there


def test_reconstruction_registers_every_view(hloc, scene, hloc_matches, tmp_path_factory):
    d = scene["dir"]
    sfm = tmp_path_factory.mktemp("sfm")
    rec = hloc["reconstruction"].main(sfm, scene["images"], d / "pairs.txt", d / "features.h5", hloc_matches,
                                      mapper_options={"num_threads": 1})
    assert rec is not None
    assert rec.num_reg_images() == 3 and sorted(im.name for im in rec.images.values()) == scene["names"]
    assert rec.num_points3D() > 50
    scene["sfm"] = sfm


def test_triangulation_gives_points_with_estimated_two_view_geometries(hloc, scene, hloc_matches, tmp_path):
    if "sfm" not in scene:
        pytest.skip("needs the model of test_reconstruction_registers_every_view")
    d = scene["dir"]
    ref = pycolmap.Reconstruction(scene["sfm"])
    rec = hloc["triangulation"].main(tmp_path / "tri", scene["sfm"], scene["images"], d / "pairs.txt",
                                     d / "features.h5", hloc_matches, estimate_two_view_geometries=True)
    assert rec.num_reg_images() == ref.num_reg_images() == 3
    assert rec.num_points3D() > 50
    # the poses are the reference's (triangulation does not move them)
    for iid, im in ref.images.items():
        np.testing.assert_allclose(rec.images[iid].cam_from_world().translation,
                                   im.cam_from_world().translation, atol=1e-9)


def test_shim_refuses_hloc_sift_features(hloc, scene, tmp_path):
    """hloc's own SIFT (extract_features.confs['sift'], pycolmap's DoG) writes 128-d descriptors, the size of
    ALIKED's, plus 'scales' and 'oris': matching them with the ALIKED weights is refused, naming the conf."""
    ef = hloc["extract_features"]
    conf = {**ef.confs["sift"], "preprocessing": {"grayscale": True, "resize_max": 320}}
    feats = ef.main(conf, scene["images"], feature_path=tmp_path / "sift.h5", image_list=scene["names"][:2])
    with h5py.File(feats, "r") as f:
        g = f[scene["names"][0]]
        assert g["descriptors"].shape[0] == 128 and "scales" in g and "oris" in g
    # hloc's own loading (match_features.main would leave its writer threads waiting after the error)
    mf = hloc["match_features"]
    Model = importlib.import_module("hloc.utils.base_model").dynamic_load(importlib.import_module("hloc.matchers"),
                                                                          "lightgluestick")
    model = Model({**confs["lightgluestick"]["model"], "device": "cpu"}).eval()
    dataset = mf.FeaturePairsDataset([tuple(scene["names"][:2])], feats, feats)
    data = next(iter(torch.utils.data.DataLoader(dataset, batch_size=1, num_workers=0)))
    assert data["descriptors0"].shape[1] == 128 and "scales0" in data and "oris0" in data
    with pytest.raises(ValueError, match=r"hloc's DoG features.*confs\['NN-ratio'\]"):
        model(data)


def test_shim_refuses_a_descriptor_size_its_weights_do_not_take(scene):
    """256-d descriptors (SuperPoint's size) given to the ALIKED weights: refused before matching."""
    model = LightGlueStickHloc({"name": "lightgluestick", "features": "aliked"}).eval()
    data = {"keypoints0": torch.rand(1, 10, 2) * 100, "keypoints1": torch.rand(1, 12, 2) * 100,
            "descriptors0": torch.rand(1, 256, 10), "descriptors1": torch.rand(1, 256, 12),
            "image0": torch.empty(1, 1, 100, 100), "image1": torch.empty(1, 1, 100, 100)}
    with pytest.raises(ValueError, match=r"expect 128-d descriptors, descriptors0 give 256-d.*superpoint\+lightglue"):
        model(data)
    data["descriptors0"], data["descriptors1"] = torch.rand(1, 128, 10), torch.rand(1, 128, 12)
    assert model(data)["matches0"].shape == (1, 10)  # the right size goes through


def test_pairs_comments_ours_accept_hlocs_do_not(hloc, scene, tmp_path):
    a, b = scene["names"][:2]
    p = tmp_path / "pairs.txt"
    p.write_text(f"# exhaustive pairs\n{a} {b}\n")
    assert read_pairs(p) == [(a, b)]
    with pytest.raises(ValueError):
        hloc["parsers"].parse_retrieval(p)
