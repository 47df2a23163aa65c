"""The LIMAP and hloc adapters on their documented input and output keys, without LIMAP or hloc installed
(tests/integrations/ runs them inside LIMAP's and hloc's own code).

LIMAP: the extractor on a real image with given segments (EDLines of the line matching benchmark's drawer
pair, shifted into the pixels of LIMAP's LSD: ours + LSD_PIXEL_OFFSET), through LIMAP 2's folder API
(``image_paths`` dict, ``pathlib.Path`` folders); the matcher's mutual matches equal ``Pipeline.match`` on
the same segments, top-k follows ``raw_line_scores``, 4- and 5-column segments give the same descinfo, and
a planted pickle in a matches file is refused without running. hloc: features.h5 / matches.h5 of
``extract`` / ``match-pairs``, loaded the way hloc's ``FeaturePairsDataset`` loads a pair; the model, also
found through the shim by hloc's ``dynamic_load`` rule, returns the matches ``match-pairs`` wrote."""

from __future__ import annotations

import importlib
import inspect
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

h5py = pytest.importorskip("h5py")
cv2 = pytest.importorskip("cv2")

from lightgluestick import Pipeline  # noqa: E402  (after importorskip)
from lightgluestick.collection import extract_features, match_pairs, names_to_pair  # noqa: E402  (after importorskip)
from lightgluestick.integrations.common import match_with_segments  # noqa: E402  (after importorskip)
from lightgluestick.integrations.hloc import HLOC_SHIM, LightGlueStickHloc, confs, install_hloc_shim  # noqa: E402  (after importorskip)
from lightgluestick.integrations.limap import (  # noqa: E402  (after importorskip)
    DESCINFO_KEYS,
    LSD_PIXEL_OFFSET,
    ExtractorOptions,
    LightGlueStickExtractor,
    LightGlueStickLineMatcher,
    MatcherOptions,
)
from lightgluestick_lab.eval.datasets import read_line_groups, read_segments  # noqa: E402  (after importorskip)

FE = dict(max_keypoints=128, resize=320, device="cpu")


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def drawer(data_dir):
    d = data_dir / "line_matching_benchmark" / "drawer"
    if not (d / "ed1.txt").exists():
        pytest.skip("line_matching_benchmark/drawer not present")
    return d


def _limap_segs(s, score=1.0):
    """Benchmark segments [L, 2, 2] (our convention) as LIMAP's LSD gives them: [L, 5] (x1 y1 x2 y2 score),
    shifted by LSD_PIXEL_OFFSET."""
    return np.concatenate([s.reshape(-1, 4) + LSD_PIXEL_OFFSET, np.full((len(s), 1), score)], 1)


@pytest.fixture(scope="module")
def limap_run(drawer, tmp_path_factory):
    torch.set_num_threads(1)
    s0, s1 = read_segments(drawer / "ed1.txt"), read_segments(drawer / "ed2.txt")
    out = tmp_path_factory.mktemp("limap")
    ex = LightGlueStickExtractor(**FE)
    paths = {0: drawer / "1.png", 7: drawer / "2.png"}
    folder = ex.extract_all_images(out, paths, {0: _limap_segs(s0), 7: _limap_segs(s1)})
    d0, d1 = ex.read_descinfo(folder, 0), ex.read_descinfo(folder, 7)
    matcher = LightGlueStickLineMatcher(ex, MatcherOptions(n_neighbors=1))
    return dict(ex=ex, s0=s0, s1=s1, d0=d0, d1=d1, matcher=matcher, folder=folder, out=out, paths=paths)


def test_limap_options_have_limaps_defaults():
    assert MatcherOptions() == (0, 20, 1, None)  # BaseMatcherOptions: topk 0, n_neighbors 20, n_jobs 1
    assert ExtractorOptions() == (True, 3000, False, False, None)  # BaseDetectorOptions


def test_limap_descinfo_keys_shapes_and_dtypes(limap_run):
    d0, s0, ex = limap_run["d0"], limap_run["s0"], limap_run["ex"]
    assert isinstance(limap_run["folder"], Path) and limap_run["folder"] == limap_run["out"] / "descinfos" / "lightgluestick"
    assert ex.get_module_name() == "lightgluestick"
    assert sorted(d0) == sorted(DESCINFO_KEYS)
    L, N, J = len(s0), len(d0["junctions"]), int(d0["num_junctions"])
    np.testing.assert_array_equal(d0["image_shape"], [480, 640])  # (H, W) of the image
    assert int(d0["num_segs"]) == L and d0["lines"].shape == (L, 2, 2)
    np.testing.assert_allclose(d0["lines"], s0 + LSD_PIXEL_OFFSET, atol=1e-4)  # the segments as given
    assert d0["junctions"].dtype == np.float32 and d0["junctions"].shape == (N, 2)
    assert d0["junc_desc"].shape == (128, N) and d0["junc_scores"].shape == (N,)
    assert d0["lines_junc_idx"].dtype == np.int64 and d0["lines_junc_idx"].shape == (L, 2)
    assert 0 < J < N and int(d0["lines_junc_idx"].max()) < J
    np.testing.assert_array_equal(d0["line_index"], np.arange(L))  # every given segment, in order
    assert d0["line_scores"].shape == (L,) and float(d0["line_scores"].max()) <= 1.0 + 1e-6
    np.testing.assert_array_equal(d0["matcher_image_size"], [320, 240])  # resize=320: processed (W, H)
    # no segments: an empty description, and nothing to match
    empty = ex.extract(limap_run["paths"][0], np.zeros((0, 5)))
    assert empty["lines"].shape == (0, 2, 2) and empty["lines_junc_idx"].shape == (0, 2)
    assert limap_run["matcher"].match_pair(empty, limap_run["d1"]).shape == (0, 2)
    with pytest.raises(ValueError, match=r"\[N, 4\] or \[N, 5\]"):
        ex.extract(limap_run["paths"][0], np.zeros((3, 3)))
    with pytest.raises(FileNotFoundError, match="not found"):
        ex.extract(limap_run["paths"][0].parent / "missing.png", np.zeros((0, 4)))
    with pytest.raises(ValueError, match="not a descinfo"):
        limap_run["matcher"].match_pair({"lines": d0["lines"]}, limap_run["d1"])


def test_limap_4_and_5_column_segments_are_scored_alike(limap_run):
    """LIMAP's batch flow reads segments back with 4 columns, its localization runner passes 5: the same
    segments give the same descinfo whatever the 5th column holds."""
    ex, s0, path = limap_run["ex"], limap_run["s0"], limap_run["paths"][0]
    five = _limap_segs(s0, score=1.0)
    five[:, 4] = np.random.default_rng(0).uniform(0.1, 50, len(five))
    d4, d5 = ex.extract(path, five[:, :4]), ex.extract(path, five)
    for k in DESCINFO_KEYS:
        np.testing.assert_array_equal(d4[k], d5[k], err_msg=k)
    np.testing.assert_array_equal(d4["line_scores"], limap_run["d0"]["line_scores"])


def test_limap_match_pair_mutual_equals_pipeline_with_the_same_segments(limap_run, drawer):
    """topk = 0 (LIMAP's default): [n, 2] rows of the given segments, exactly Pipeline.match on the segments
    in our convention, and mostly the benchmark's GT."""
    m, s0, s1 = limap_run["matcher"], limap_run["s0"], limap_run["s1"]
    got = m.match_pair(limap_run["d0"], limap_run["d1"])
    assert got.dtype == np.int64 and got.ndim == 2 and got.shape[1] == 2 and len(got) > 10
    assert got[:, 0].min() >= 0 and got[:, 0].max() < len(s0) and got[:, 1].max() < len(s1)
    assert len(np.unique(got[:, 0])) == len(got) and len(np.unique(got[:, 1])) == len(got)  # mutual
    ref = match_with_segments(Pipeline(limap_run["ex"].frontend, m.net), str(drawer / "1.png"),
                              str(drawer / "2.png"), s0, s1)
    np.testing.assert_array_equal(got, ref.line_matches)
    groups = read_line_groups(drawer / "ed_GroundTruthMatches.txt", len(s0), len(s1))
    gt = {(int(i), int(j)) for g0, g1 in groups for i in g0 for j in g1}
    assert np.mean([(int(i), int(j)) in gt for i, j in got]) > 0.5  # a wrong row mapping gives ~0
    # LIMAP's folder API: one matches_<id>.npy per image, {neighbour id: matches}
    folder = m.match_all_exhaustive_pairs(limap_run["out"], [0, 7], limap_run["folder"])
    assert folder == limap_run["out"] / "lightgluestick_n1_top0"
    saved = m.read_match(folder, 0)
    assert list(saved) == [7]
    np.testing.assert_array_equal(saved[7], got)
    # n_jobs: images matched on threads, the same files
    m2 = LightGlueStickLineMatcher(limap_run["ex"], MatcherOptions(n_neighbors=2, n_jobs=2), matcher=m.net)
    folder2 = m2.match_all_neighbors(limap_run["out"], [0, 7], {0: [7], 7: [0]}, limap_run["folder"])
    assert folder2.name == "lightgluestick_n2_top0"
    for i, j in ((0, 7), (7, 0)):
        np.testing.assert_array_equal(m2.read_match(folder2, i)[j], m.read_match(folder, i)[j])
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="n_jobs"):
            LightGlueStickLineMatcher(limap_run["ex"], MatcherOptions(n_jobs=bad), matcher=m.net)
    with pytest.raises(FileNotFoundError, match="no descinfo"):
        m.match_all_exhaustive_pairs(limap_run["out"], [0, 7, 9], limap_run["folder"])


def test_limap_topk_follows_raw_line_scores(limap_run):
    m0 = limap_run["matcher"]
    d0, d1 = limap_run["d0"], limap_run["d1"]
    raw = m0.raw_line_scores(d0, d1)
    L0, L1 = len(limap_run["s0"]), len(limap_run["s1"])
    assert raw.shape == (L0, L1)
    m3 = LightGlueStickLineMatcher(limap_run["ex"], MatcherOptions(topk=3), matcher=m0.net)
    got = m3.match_pair(d0, d1)
    assert got.shape == (3 * L0, 2) and got.dtype == np.int64
    np.testing.assert_array_equal(got[:, 0], np.repeat(np.arange(L0), 3))
    chosen = raw[got[:, 0], got[:, 1]].reshape(L0, 3)
    assert np.all(np.diff(chosen, axis=1) <= 0)  # best first
    third = chosen[:, 2:3]
    assert np.all((raw >= third).sum(1) >= 3) and np.all((raw > third).sum(1) <= 2)  # the 3 largest
    mutual = m0.match_pair(d0, d1)
    top3 = {(int(i), int(j)) for i, j in got}
    assert np.mean([(int(i), int(j)) in top3 for i, j in mutual]) > 0.9  # mutual matches score high
    big = LightGlueStickLineMatcher(limap_run["ex"], MatcherOptions(topk=10 ** 6), matcher=m0.net)
    assert big.match_pair(d0, d1).shape == (L0 * L1, 2)  # k = min(topk, L2)
    with pytest.raises(ValueError, match="topk"):
        LightGlueStickLineMatcher(limap_run["ex"], MatcherOptions(topk=-1), matcher=m0.net)


class _Planted:
    """Unpickling this calls ``open(path, "w")``: a file appears if the reader executes the pickle."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_limap_read_match_never_runs_code(tmp_path):
    """A matches file with a planted pickle: numpy's allow_pickle load runs it (the plant works), our
    reader refuses it and nothing runs; LIMAP-format files of arrays read back."""
    marker = tmp_path / "ran"
    folder = tmp_path / "matches"
    folder.mkdir()
    evil = folder / "matches_3.npy"
    with open(evil, "wb") as f:
        np.save(f, np.array({1: _Planted(marker)}, dtype=object), allow_pickle=True)
    with open(evil, "rb") as f:
        np.load(f, allow_pickle=True)
    assert marker.exists()
    marker.unlink()
    ex = types.SimpleNamespace(frontend=None, device="cpu")
    m = LightGlueStickLineMatcher(ex, matcher=torch.nn.Linear(1, 1))
    with pytest.raises(ValueError, match=r"matches_3\.npy.*refused to load '(io|builtins)\.open'"):
        m.read_match(folder, 3)
    assert not marker.exists()
    # what LIMAP's limapio.save_npy writes (a dict of int64 arrays in a 0-d object array) reads back
    good = {1: np.array([[0, 2], [5, 1]], np.int64), 4: np.zeros((0, 2), np.int64)}
    with open(folder / "matches_0.npy", "wb") as f:
        np.save(f, np.array(good, dtype=object))
    back = m.read_match(folder, 0)
    assert sorted(back) == [1, 4] and all(np.array_equal(back[k], good[k]) for k in good)
    m.save_match(folder, 2, good)
    assert all(np.array_equal(m.read_match(folder, 2)[k], good[k]) for k in good)
    # other layouts are refused by name
    np.save(folder / "matches_5.npy", np.arange(4))
    with pytest.raises(ValueError, match="not LIMAP's pickled matches dict"):
        m.read_match(folder, 5)
    with open(folder / "matches_6.npy", "wb") as f:
        np.save(f, np.array({1: "x"}, dtype=object))
    with pytest.raises(ValueError, match=r"not an \[n, 2\] integer array"):
        m.read_match(folder, 6)
    (folder / "matches_8.npy").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="not a .npy file"):
        m.read_match(folder, 8)


# ---- hloc -----------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def hloc_files(data_dir, tmp_path_factory):
    torch.set_num_threads(1)
    root = data_dir / "line_images" / "images"
    names = sorted(p.name for p in root.glob("*_entry-P10_*.jpg"))[:2]
    if len(names) < 2:
        pytest.skip("entry-P10 images not found")
    d = tmp_path_factory.mktemp("hloc")
    (d / "list.txt").write_text("\n".join(names) + "\n")
    extract_features(root, d / "features.h5", image_list=d / "list.txt", num_workers=0, progress=False,
                     max_keypoints=128, max_lines=40, resize=320, device="cpu")
    match_pairs(d / "features.h5", [tuple(names)], d / "matches.h5", batch_size=1, device="cpu", progress=False)
    return d, names


def _hloc_pair(features, name0, name1, drop=()):
    """hloc's FeaturePairsDataset: every dataset as float, with the index suffix, + image0/1 of the
    image size; then the DataLoader's batch dimension."""
    data = {}
    with h5py.File(features, "r") as f:
        for i, name in enumerate((name0, name1)):
            g = f[name]
            for k, v in g.items():
                if k not in drop:
                    data[f"{k}{i}"] = torch.from_numpy(v[()]).float()
            data[f"image{i}"] = torch.empty((1,) + tuple(int(x) for x in g["image_size"][()])[::-1])
    return {k: v[None] for k, v in data.items()}


def test_hloc_model_returns_what_match_pairs_wrote(hloc_files):
    d, (a, b) = hloc_files
    model = LightGlueStickHloc(confs["lightgluestick"]["model"]).eval()
    assert model.conf["depth_confidence"] == -1 and model.conf["features"] == "aliked"
    data = _hloc_pair(d / "features.h5", a, b)
    assert data["descriptors0"].shape[1] == 128 and data["lines_junc_idx0"].dtype == torch.float32
    pred = model(data)
    with h5py.File(d / "matches.h5", "r") as f:
        g = f[names_to_pair(a, b)]
        ref = {k: g[k][()] for k in g}
    n0, n1 = data["keypoints0"].shape[1], data["keypoints1"].shape[1]
    assert pred["matches0"].shape == (1, n0) and pred["matches1"].shape == (1, n1)
    m0 = pred["matches0"][0].numpy()
    assert m0.min() >= -1 and m0.max() < n1 and (m0 > -1).sum() > 20
    np.testing.assert_array_equal(m0, ref["matches0"])
    np.testing.assert_allclose(pred["matching_scores0"][0].numpy(), ref["matching_scores0"], atol=1e-6)
    np.testing.assert_array_equal(pred["line_matches0"][0].numpy(), ref["line_matches0"])
    # hloc's writer keeps matches0 as int16 and the scores as float16: still the same matches
    assert np.array_equal(pred["matches0"][0].short().numpy().astype(np.int32), ref["matches0"])
    # points only (features without lines, as hloc's own extractors write them)
    pts = model(_hloc_pair(d / "features.h5", a, b, drop=("lines_junc_idx", "line_scores", "lines")))
    assert pts["matches0"].shape == (1, n0) and pts["line_matches0"].shape == (1, 0)
    assert int(pts["matches0"].max()) < n1 and int((pts["matches0"] > -1).sum()) > 20
    with pytest.raises(KeyError, match="descriptors1"):
        model({k: v for k, v in data.items() if k != "descriptors1"})
    with pytest.raises(ValueError, match="unknown conf"):
        LightGlueStickHloc({"name": "lightgluestick", "weight": "x"})


_BASE_MODEL = '''
import inspect
from abc import ABCMeta, abstractmethod
from copy import copy
from torch import nn


class BaseModel(nn.Module, metaclass=ABCMeta):  # the contract of hloc/utils/base_model.py
    default_conf = {}
    required_inputs = []

    def __init__(self, conf):
        super().__init__()
        self.conf = conf = {**self.default_conf, **conf}
        self.required_inputs = copy(self.required_inputs)
        self._init(conf)

    def forward(self, data):
        for key in self.required_inputs:
            assert key in data, key
        return self._forward(data)

    @abstractmethod
    def _init(self, conf):
        raise NotImplementedError

    @abstractmethod
    def _forward(self, data):
        raise NotImplementedError
'''


def test_hloc_shim_is_found_by_dynamic_load_rule(hloc_files, tmp_path, monkeypatch):
    """The shim in a package laid out like hloc's: the one BaseModel subclass defined in the module
    (hloc's dynamic_load rule) is ours, and it matches as the plain model does."""
    d, (a, b) = hloc_files
    pkg = tmp_path / "hloc_like"
    (pkg / "utils").mkdir(parents=True)
    (pkg / "matchers").mkdir()
    for p in (pkg, pkg / "utils", pkg / "matchers"):
        (p / "__init__.py").write_text("")
    (pkg / "utils" / "base_model.py").write_text(_BASE_MODEL)
    path = install_hloc_shim(pkg / "matchers")
    assert path.read_text() == HLOC_SHIM and install_hloc_shim(pkg / "matchers") == path  # idempotent
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        module = importlib.import_module("hloc_like.matchers.lightgluestick")
        base = importlib.import_module("hloc_like.utils.base_model").BaseModel
        classes = [c for _, c in inspect.getmembers(module, inspect.isclass)
                   if c.__module__ == module.__name__ and issubclass(c, base)]
        assert len(classes) == 1
        model = classes[0](confs["lightgluestick"]["model"]).eval()
        assert isinstance(model, base) and isinstance(model, LightGlueStickHloc)
        pred = model(_hloc_pair(d / "features.h5", a, b))
    finally:
        for k in [k for k in sys.modules if k.startswith("hloc_like")]:
            del sys.modules[k]
    with h5py.File(d / "matches.h5", "r") as f:
        np.testing.assert_array_equal(pred["matches0"][0].numpy(), f[names_to_pair(a, b)]["matches0"][()])
    (pkg / "matchers" / "other.py").write_text("x = 1\n")
    with pytest.raises(ValueError, match="not our shim"):
        install_hloc_shim(pkg / "matchers", name="other")
    with pytest.raises(ValueError, match="not found"):
        install_hloc_shim(tmp_path / "nope")
