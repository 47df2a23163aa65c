"""Image collections: ``extract`` -> features.h5, ``match-pairs`` -> matches.h5.

Small front-end settings throughout (128 keypoints, 40 lines, images resized to 320 px) and one torch thread
(subprocesses too), so that the machine's other work changes no result between runs."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

h5py = pytest.importorskip("h5py")

from _cli_run import main_out_err, run_module, subprocess_env  # noqa: E402  (after importorskip)
from _features_h5 import feature_image, feature_scene, read_datasets, write_features  # noqa: E402  (after importorskip)
from _models import active_line_path  # noqa: E402  (after importorskip)

from lightgluestick import Frontend, Pipeline  # noqa: E402  (after importorskip)
from lightgluestick.cli import main  # noqa: E402  (after importorskip)
from lightgluestick.collection import (  # noqa: E402  (after importorskip)
    Entry,
    H5Store,
    extract_features,
    match_pairs,
    names_to_pair,
    pairs_from_spec,
    read_pairs,
    unique_pairs,
)
from lightgluestick.collection.store import parts_dir  # noqa: E402  (after importorskip)

REPO = Path(__file__).resolve().parents[1]
OPTS = dict(max_keypoints=128, max_lines=40, resize=320, device="cpu")
CLI_OPTS = ["--max-keypoints", "128", "--max-lines", "40", "--resize", "320", "--device", "cpu"]


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def images(data_dir):
    """The shared line_images folder and the names of its entry-P10 scene (10 views, 640x427)."""
    root = data_dir / "line_images" / "images"
    names = sorted(p.name for p in root.glob("*_entry-P10_*.jpg"))
    if len(names) < 5:
        pytest.skip("entry-P10 images not found")
    return root, names


@pytest.fixture(scope="session")
def features(images, tmp_path_factory):
    """features.h5 of five entry-P10 views (extracted once per session, two decoding workers)."""
    root, names = images
    d = tmp_path_factory.mktemp("features")
    (d / "list.txt").write_text("# five views\n" + "\n".join(names[:5]) + "\n")
    torch.set_num_threads(1)
    extract_features(root, d / "features.h5", image_list=d / "list.txt", num_workers=2, progress=False, **OPTS)
    return d / "features.h5", names[:5]


def _read_all(path):
    """{group path: {dataset: array}} and the file attributes of an HDF5 file."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out.setdefault(obj.parent.name.strip("/"), {})[obj.name.rsplit("/", 1)[1]] = obj[()]
        f.visititems(visit)
        attrs = {k: f.attrs[k] for k in f.attrs}
    return out, attrs


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


# ---- names and pairs ----------------------------------------------------------------------------

def test_pair_names_and_pair_specs(tmp_path):
    assert names_to_pair("sub/a.jpg", "b/c/d.png") == "sub-a.jpg/b-c-d.png"  # hloc's names_to_pair
    names = ["c", "a", "d", "b"]
    assert pairs_from_spec("exhaustive", names) == [("a", "b"), ("a", "c"), ("a", "d"), ("b", "c"), ("b", "d"), ("c", "d")]
    assert pairs_from_spec("sequential:2", names) == [("a", "b"), ("a", "c"), ("b", "c"), ("b", "d"), ("c", "d")]
    assert pairs_from_spec("sequential:9", names) == pairs_from_spec("exhaustive", names)
    f = tmp_path / "pairs.txt"
    f.write_text("# comment\n\nx.jpg y.jpg\n  y.jpg x.jpg\nx.jpg ./z.jpg\nx.jpg y.jpg\n")
    assert read_pairs(f) == [("x.jpg", "y.jpg"), ("y.jpg", "x.jpg"), ("x.jpg", "z.jpg"), ("x.jpg", "y.jpg")]
    assert unique_pairs(read_pairs(f)) == [("x.jpg", "y.jpg"), ("x.jpg", "z.jpg")]
    f.write_text("x.jpg y.jpg\nx.jpg\n")
    with pytest.raises(ValueError, match="line 2"):
        read_pairs(f)
    for bad in ("sequential:0", "sequential:x"):
        with pytest.raises(ValueError, match="sequential:N"):
            pairs_from_spec(bad, names)


# ---- extract ------------------------------------------------------------------------------------

def test_extract_layout_is_hloc_plus_lines(images, features):
    root, _ = images
    path, names = features
    data, attrs = _read_all(path)
    assert sorted(data) == sorted(names)
    cfg = json.loads(attrs["config"])
    assert cfg["frontend"]["max_keypoints"] == 128 and cfg["frontend"]["resize"] == 320 and cfg["descriptor_dim"] == 128
    assert attrs["format"] == "lightgluestick-features-v1" and attrs["lightgluestick_version"]
    fe = Frontend(**OPTS)
    wf = fe.extract(str(root / names[0]))
    nodes, segs = fe.to_original(wf)
    g = data[names[0]]
    with h5py.File(path, "r") as f:
        ga = dict(f[names[0]].attrs)
    N, L, J = wf.num_nodes, wf.num_lines, wf.num_junctions
    assert g["keypoints"].dtype == np.float32 and g["keypoints"].shape == (N, 2)
    np.testing.assert_array_equal(g["keypoints"], nodes.numpy())  # original pixels, junctions first
    np.testing.assert_array_equal(g["descriptors"], wf.node_descriptors.T.numpy())  # hloc's D x N
    assert g["descriptors"].shape == (128, N) and g["scores"].shape == (N,)
    np.testing.assert_array_equal(g["image_size"], [640, 427])  # (W, H) of the original file
    np.testing.assert_array_equal(g["lines"], segs.numpy())
    assert g["lines"].shape == (L, 2, 2) and g["line_scores"].shape == (L,)
    assert g["lines_junc_idx"].dtype == np.int32 and int(g["lines_junc_idx"].max()) < J == int(ga["num_junctions"])
    np.testing.assert_array_equal(g["matcher_keypoints"], wf.nodes.numpy())
    np.testing.assert_array_equal(ga["matcher_image_size"], [320, 214])
    # processed -> original pixels: x = (x' + 0.5) / s - 0.5 (pixel centres at integers)
    back = (g["matcher_keypoints"].astype(np.float64) + 0.5) / ga["scale"] - 0.5
    np.testing.assert_allclose(back, g["keypoints"], atol=1e-3)
    assert g["keypoints"][:, 0].max() <= 639.5 and g["keypoints"][:, 1].max() <= 426.5


def test_extract_skips_what_is_done_and_refuses_another_configuration(images, tmp_path, capsys):
    root, names = images
    lst = tmp_path / "list.txt"
    lst.write_text(names[0] + "\n")
    out = tmp_path / "f.h5"
    r1 = extract_features(root, out, image_list=lst, num_workers=0, progress=False, **OPTS)
    assert r1.extracted == [names[0]]
    before = out.read_bytes()
    r2 = extract_features(root, out, image_list=lst, num_workers=0, progress=False, **OPTS)
    assert r2.extracted == [] and r2.skipped == [names[0]] and out.read_bytes() == before
    other = dict(OPTS, max_keypoints=64)
    with pytest.raises(ValueError, match="another configuration.*max_keypoints: 128 in the file, 64 now"):
        extract_features(root, out, image_list=lst, num_workers=0, progress=False, **other)
    assert out.read_bytes() == before
    code = main(["extract", "--images", str(root), "--image-list", str(lst), "--out", str(out), "--num-workers", "0",
                 "--max-keypoints", "64", "--max-lines", "40", "--resize", "320", "--device", "cpu"])
    err = capsys.readouterr().err
    assert code == 2 and "another configuration" in err and "--overwrite" in err
    assert len([line for line in err.splitlines() if "error" in line]) == 1
    r3 = extract_features(root, out, image_list=lst, num_workers=0, progress=False, overwrite=True, **other)
    assert r3.extracted == [names[0]]
    with h5py.File(out, "r") as f:
        assert json.loads(f.attrs["config"])["frontend"]["max_keypoints"] == 64
        assert f[names[0]]["keypoints"].shape[0] - f[names[0]].attrs["num_junctions"] <= 64


def test_extract_image_list_naming_missing_files_is_refused(images, tmp_path, capsys):
    root, names = images
    lst = tmp_path / "list.txt"
    lst.write_text("\n".join([names[0]] + [f"missing_{k}.jpg" for k in range(7)]) + "\n")
    out = tmp_path / "f.h5"
    code = main(["extract", "--images", str(root), "--image-list", str(lst), "--out", str(out)] + CLI_OPTS)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "7 file(s) not in" in err[0] and "'missing_0.jpg'" in err[0] and "(and 2 more)" in err[0]
    assert "missing_6.jpg" not in err[0] and not out.exists() and not parts_dir(out).exists()


# ---- match-pairs --------------------------------------------------------------------------------

def test_match_pairs_equals_pipeline_match(images, features, tmp_path):
    """Rebuilt from features.h5, the matcher sees what Pipeline.match feeds it: the same matches."""
    root, _ = images
    path, names = features
    before = path.read_bytes()
    a, b = names[0], names[2]
    out = tmp_path / "m.h5"
    rep = match_pairs(path, [(a, b)], out, batch_size=1, device="cpu", progress=False)
    assert rep.matched == [(a, b)] and path.read_bytes() == before  # the input is not modified
    res = Pipeline(**OPTS).match(str(root / a), str(root / b))
    with h5py.File(out, "r") as f:
        g = f[names_to_pair(a, b)]
        assert (g.attrs["name0"], g.attrs["name1"]) == (a, b)
        m0, s0 = g["matches0"][()], g["matching_scores0"][()]
        lm0, ls0 = g["line_matches0"][()], g["line_matching_scores0"][()]
    assert m0.dtype == np.int32 and m0.shape == (len(res.keypoints0),) and lm0.shape == (len(res.lines0),)
    i = np.nonzero(m0 > -1)[0]
    np.testing.assert_array_equal(np.stack([i, m0[i]], 1), res.point_matches)
    np.testing.assert_allclose(s0[i], res.point_scores, atol=1e-6)
    j = np.nonzero(lm0 > -1)[0]
    np.testing.assert_array_equal(np.stack([j, lm0[j]], 1), res.line_matches)
    np.testing.assert_allclose(ls0[j], res.line_scores, atol=1e-6)
    assert len(res.point_matches) > 20 and len(res.line_matches) > 5  # a real overlap, not an empty answer
    assert np.all(s0[m0 == -1] <= 0.1)  # hloc's convention: -1 = unmatched


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_batched_equals_single(features, tmp_path, dtype):
    """B = 4 (padding + masks) against B = 1. The matches are identical. In float32 the scores differ by
    rounding only: a 1-ulp change of the input descriptors moves the scores by about 1e-5, and a batch
    changes the kernels' rounding as much (even the same pair four times, with no padding), so 5e-5 is the
    float32 bound; in float64 the batched and single scores agree to rounding before they are stored as
    float32."""

    path, names = features
    pairs = [(names[0], names[1]), (names[2], names[0]), (names[1], names[3]), (names[3], names[2]), (names[0], names[3])]
    if dtype == "float64":  # slower: three pairs, in one batch of 3
        pairs = pairs[:3]

    def matcher():
        m = active_line_path(depth_confidence=-1, width_confidence=-1)
        return m.double() if dtype == "float64" else m

    one = tmp_path / "b1.h5"
    four = tmp_path / "b4.h5"
    match_pairs(path, pairs, one, batch_size=1, matcher=matcher(), device="cpu", progress=False)
    # batch_nodes=0: one padded call per batch of 4, whatever the node counts (no CPU cap)
    match_pairs(path, pairs, four, batch_size=4, batch_nodes=0, matcher=matcher(), device="cpu", progress=False)
    d1, a1 = _read_all(one)
    d4, a4 = _read_all(four)
    assert sorted(d1) == sorted(d4) == sorted(names_to_pair(a, b) for a, b in pairs)
    assert a1["config"] == a4["config"]  # the batch size is not part of the configuration
    tol = 5e-5 if dtype == "float32" else 1e-6
    sizes = set()
    for key in d1:
        for k in ("matches0", "line_matches0"):
            np.testing.assert_array_equal(d1[key][k], d4[key][k], err_msg=f"{key} {k}")
        for k in ("matching_scores0", "line_matching_scores0"):
            np.testing.assert_allclose(d1[key][k], d4[key][k], atol=tol, rtol=0, err_msg=f"{key} {k}")
        sizes.add(len(d1[key]["matches0"]))
    assert len(sizes) == 3 or dtype == "float32" and len(sizes) >= 3  # pairs of different sizes: padding used


def test_match_pairs_refuses_another_configuration(features, tmp_path, capsys):
    path, names = features
    out = tmp_path / "m.h5"
    match_pairs(path, [(names[0], names[1])], out, batch_size=1, device="cpu", progress=False)
    before = out.read_bytes()
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"{names[0]} {names[1]}\n{names[1]} {names[2]}\n")
    code = main(["match-pairs", "--features", str(path), "--pairs", str(pairs), "--out", str(out),
                 "--depth-confidence", "0.9", "--device", "cpu"])
    err = capsys.readouterr().err
    assert code == 2 and "another configuration" in err and "depth_confidence: -1.0 in the file, 0.9 now" in err
    assert out.read_bytes() == before
    # same configuration: the pair already there (in either order) is not matched again
    rep = match_pairs(path, [(names[1], names[0]), (names[1], names[2])], out, device="cpu", progress=False)
    assert rep.already == [(names[1], names[0])] and rep.matched == [(names[1], names[2])]


def test_pairs_naming_unknown_images_are_refused_before_any_work(features, tmp_path, capsys, monkeypatch):
    import lightgluestick.matching as lm

    def refuse(*a, **k):
        raise AssertionError("a matcher was built before the pairs were checked")

    monkeypatch.setattr(lm, "LightGlueStick", refuse)
    path, names = features
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("".join(f"{names[0]} nope_{k}.jpg\n" for k in range(8)))
    out = tmp_path / "m.h5"
    code = main(["match-pairs", "--features", str(path), "--pairs", str(pairs), "--out", str(out), "--device", "cpu"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "8 image(s) not in the features file" in err[0] and "'nope_0.jpg'" in err[0] and "(and 3 more)" in err[0]
    assert not out.exists() and not parts_dir(out).exists()


def test_unreadable_image_is_reported_and_its_pairs_skipped(images, tmp_path, capsys):
    root, names = images
    d = tmp_path / "imgs"
    (d / "sub").mkdir(parents=True)
    os.symlink(root / names[0], d / "a.jpg")
    os.symlink(root / names[1], d / "sub" / "b.jpg")
    (d / "broken.jpg").write_bytes(b"\xff\xd8 this is not a jpeg")
    feats, out = tmp_path / "f.h5", tmp_path / "m.h5"
    code = main(["extract", "--images", str(d), "--out", str(feats), "--num-workers", "1"] + CLI_OPTS)
    cap = capsys.readouterr()
    warn = [line for line in cap.err.splitlines() if "warning" in line]
    assert code == 0 and len(warn) == 1 and "1 image(s) could not be used" in warn[0] and "'broken.jpg'" in warn[0]
    assert "extracted 2 image(s)" in cap.out
    with h5py.File(feats, "r") as f:
        assert "cannot decode" in f["broken.jpg"].attrs["error"] and len(f["broken.jpg"]) == 0
        assert "keypoints" in f["sub/b.jpg"]  # nested groups, hloc's naming
    code = main(["match-pairs", "--features", str(feats), "--pairs", "exhaustive", "--out", str(out),
                 "--device", "cpu", "--batch-size", "2"])
    cap = capsys.readouterr()
    warn = [line for line in cap.err.splitlines() if "warning" in line]
    assert code == 0 and len(warn) == 1 and "skipped 2 pair(s)" in warn[0] and "'broken.jpg' (2 pair(s)" in warn[0]
    data, _ = _read_all(out)
    assert list(data) == ["a.jpg/sub-b.jpg"]  # the one good pair, hloc's pair name


# ---- crash safety -------------------------------------------------------------------------------

def _entry(v):
    return Entry(datasets={"matches0": np.full(3, v, np.int32)}, attrs={"name0": "x"})


def test_store_recovers_from_a_killed_writer(tmp_path):
    out = tmp_path / "m.h5"
    cfg = {"a": 1}
    s = H5Store(out, "fmt", cfg, marker="matches0")
    s.write({"p/q": _entry(1), "p/r": _entry(2)})
    s.write({"s/t": _entry(3)})
    parts = parts_dir(out)
    # what a kill leaves: a half-written part under its temporary name, a half-merged file, and (disk
    # damage; renames make it impossible otherwise) a part HDF5 cannot read
    (parts / ".part_0000002.h5.tmp999").write_bytes(b"\x89HDF half")
    (parts / ".merge.h5.tmp999").write_bytes(b"half")
    (parts / "part_0000009.h5").write_bytes(b"not hdf5")
    warned = []
    s2 = H5Store(out, "fmt", cfg, marker="matches0", warn=warned.append)
    assert s2.entries == {"p/q": None, "p/r": None, "s/t": None}
    assert len(warned) == 1 and "part_0000009.h5" in warned[0]
    assert sorted(p.name for p in parts.iterdir()) == ["part_0000000.h5", "part_0000001.h5"]
    s2.write({"p/q": _entry(7)})  # a later part wins
    s2.finish()
    assert not parts.exists()
    data, attrs = _read_all(out)
    assert {k: int(v["matches0"][0]) for k, v in data.items()} == {"p/q": 7, "p/r": 2, "s/t": 3}
    assert json.loads(attrs["config"]) == cfg and attrs["format"] == "fmt"
    with pytest.raises(ValueError, match="another configuration.*a: 1 in the file, 2 now"):
        H5Store(out, "fmt", {"a": 2}, marker="matches0")
    out.write_bytes(b"\x89HDF\r\n\x1a\n damaged")
    with pytest.raises(ValueError, match="HDF5 cannot read it"):
        H5Store(out, "fmt", cfg, marker="matches0")
    assert H5Store(out, "fmt", cfg, marker="matches0", overwrite=True).entries == {}
    out.write_bytes(b"garbage")  # not an HDF5 file at all: never replaced
    with pytest.raises(ValueError, match="is not an HDF5 file"):
        H5Store(out, "fmt", cfg, marker="matches0", overwrite=True)


@pytest.mark.slow
def test_kill_9_mid_run_loses_only_the_batch_in_flight(features, tmp_path):
    """A real match-pairs process killed with SIGKILL mid-run: the output still opens (the previous run's
    pairs), the rerun computes only what was not stored, and the result equals an uninterrupted run."""
    path, names = features
    first = tmp_path / "first.txt"
    first.write_text(f"{names[0]} {names[1]}\n{names[3]} {names[4]}\n")
    ref = tmp_path / "ref.h5"
    match_pairs(path, first, ref, batch_size=1, device="cpu", progress=False)
    match_pairs(path, "exhaustive", ref, batch_size=1, device="cpu", progress=False)

    out = tmp_path / "m.h5"
    cmd = [sys.executable, "-m", "lightgluestick", "match-pairs", "--features", str(path), "--out", str(out),
           "--device", "cpu", "--batch-size", "1"]
    r = subprocess.run(cmd + ["--pairs", str(first)], env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    proc = subprocess.Popen(cmd + ["--pairs", "exhaustive"], env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    parts = parts_dir(out)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if parts.is_dir() and any(p.name.startswith("part_") for p in parts.iterdir()):
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL

    with h5py.File(out, "r") as f:  # the output opens: it is the file of the finished first run
        assert sorted(f.attrs) == ["config", "format", "lightgluestick_version"]
    data, _ = _read_all(out)
    assert sorted(data) == sorted([names_to_pair(names[0], names[1]), names_to_pair(names[3], names[4])])
    stored = sum(1 for p in parts.iterdir() if p.name.startswith("part_"))
    assert stored >= 1

    r = subprocess.run(cmd + ["--pairs", "exhaustive"], env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"matched {8 - stored} pair(s)" in r.stdout and f"{2 + stored} already in the file" in r.stdout, r.stdout
    assert not parts.exists()
    d_out, a_out = _read_all(out)
    d_ref, a_ref = _read_all(ref)
    assert sorted(d_out) == sorted(d_ref) and len(d_ref) == 10
    for key in d_ref:
        assert sorted(d_out[key]) == sorted(d_ref[key])
        for k in d_ref[key]:
            np.testing.assert_array_equal(d_out[key][k], d_ref[key][k], err_msg=f"{key} {k}")
    assert a_out["config"] == a_ref["config"]


@pytest.mark.parametrize("args,needle", [
    (["match-pairs", "--features", "f.h5", "--pairs", "exhaustive", "--out", "m.h5", "--batch-size", "0"], "--batch-size"),
    (["match-pairs", "--features", "f.h5", "--pairs", "exhaustive"], "required"),
    (["match-pairs", "--features", "no_such.h5", "--pairs", "exhaustive", "--out", "m.h5"], "features file not found"),
    (["extract", "--images", "no_such_dir", "--out", "f.h5"], "images folder not found"),
    (["extract", "--images", ".", "--out", "f.h5", "--num-workers", "-1"], "--num-workers"),
])
def test_collection_usage_errors(args, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_sequential_pairs_file_refused_when_malformed(features, tmp_path, capsys):
    path, _ = features
    code = main(["match-pairs", "--features", str(path), "--pairs", "sequential:0", "--out", str(tmp_path / "m.h5")])
    err = capsys.readouterr().err
    assert code == 2 and "sequential:N" in err and len(err.strip().splitlines()) == 1


def test_bench_pairs_table():
    from lightgluestick_lab.bench.pairs import format_table, run

    res = run(batch_sizes=(1, 3), keypoints=40, lines=6, pairs=3, repeats=1, threads=2, batch_nodes=60)
    table = format_table(res)
    assert "CPU capability" in table and torch.backends.cpu.get_cpu_capability() in table
    rows = [line for line in table.splitlines() if line.startswith("| 1 |") or line.startswith("| 3 |")]
    assert len(rows) == 4 and rows[0].startswith("| 1 | no cap | 3 | 1 (2) |") and rows[0].endswith("| 1.00 |")
    lo, hi = res["nodes"]
    assert hi <= 60 < 2 * lo  # so the capped rows run one pair per call
    assert rows[1].startswith("| 3 | no cap | 1 | 1 (2) |") and rows[2].startswith("| 3 | <= 60 | 3 | 1 (2) |")
    assert rows[3].startswith("| 3 | <= 60 | 3 | 2 (1) |")
    for what in ("no cap, 1 at once", "<= 60 nodes, 1 at once", "<= 60 nodes, 2 at once"):
        assert f"B=3 ({what}) against B=1: matches identical" in table


def _fake_item(n0: int, n1: int) -> dict:
    return {"keypoints0": torch.zeros(1, n0, 2), "keypoints1": torch.zeros(1, n1, 2)}


def test_batch_groups_cap_padded_nodes():
    from lightgluestick.collection.match import batch_groups

    items = [_fake_item(500, 400), _fake_item(300, 600), _fake_item(700, 100), _fake_item(2500, 10), _fake_item(10, 10)]
    # widest so far x (pairs + 1) > cap starts a new group; a pair over the cap alone forms its own group
    assert batch_groups(items, 2100) == [[0, 1, 2], [3], [4]]  # 3 x 700 = 2100
    assert batch_groups(items, 2048) == [[0, 1], [2], [3], [4]]
    assert batch_groups(items, 1200) == [[0, 1], [2], [3], [4]]
    assert batch_groups(items, 1) == [[0], [1], [2], [3], [4]]
    assert batch_groups(items, 0) == batch_groups(items, None) == [[0, 1, 2, 3, 4]]
    assert batch_groups([], 2048) == []


def test_match_items_cap_gives_the_same_matches_and_refuses_bad_caps():
    from lightgluestick.collection.match import match_items
    from lightgluestick_lab.bench.matcher import synthetic_wireframe_pair

    m = active_line_path(depth_confidence=-1, width_confidence=-1)
    items = [synthetic_wireframe_pair(60, 8, seed=s) for s in range(3)]
    whole = match_items(m, items)
    parts = match_items(m, items, max_nodes=1)  # one pair per call
    assert len(whole) == len(parts) == 3
    for w, p in zip(whole, parts, strict=True):
        np.testing.assert_array_equal(w["matches0"], p["matches0"])
        np.testing.assert_array_equal(w["line_matches0"], p["line_matches0"])
        np.testing.assert_allclose(w["matching_scores0"], p["matching_scores0"], atol=1e-4, rtol=0)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        threaded = match_items(m, items, max_nodes=1, workers=2)  # two calls at once, one thread each
        assert torch.get_num_threads() == 2  # restored
    finally:
        torch.set_num_threads(before)
    for w, p in zip(whole, threaded, strict=True):
        np.testing.assert_array_equal(w["matches0"], p["matches0"])
        np.testing.assert_array_equal(w["line_matches0"], p["line_matches0"])
        np.testing.assert_allclose(w["line_matching_scores0"], p["line_matching_scores0"], atol=1e-4, rtol=0)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="max_nodes"):
            match_items(m, items, max_nodes=bad)
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="workers"):
            match_items(m, items, workers=bad)


def test_match_pairs_refuses_bad_batch_nodes(features, tmp_path, capsys):
    path, names = features
    with pytest.raises(ValueError, match="batch_nodes"):
        match_pairs(path, [(names[0], names[1])], tmp_path / "m.h5", batch_nodes=-3, device="cpu", progress=False)
    code = main(["match-pairs", "--features", str(path), "--pairs", "exhaustive", "--out", str(tmp_path / "m.h5"),
                 "--batch-nodes", "-3"])
    err = capsys.readouterr().err
    assert code == 2 and "--batch-nodes" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "m.h5").exists()


def test_output_of_another_kind_is_refused_even_with_overwrite(features, tmp_path, capsys):
    path, _ = features
    jpeg = tmp_path / "b.jpg"
    jpeg.write_bytes(b"\xff\xd8\xff\xe0" + b"\0" * 64)
    before = jpeg.read_bytes()
    with pytest.raises(ValueError, match="is not an HDF5 file.*with or without --overwrite"):
        H5Store(jpeg, "fmt", {}, marker="matches0", overwrite=True)
    cmd = ["match-pairs", "--features", str(path), "--pairs", "exhaustive"]
    assert main(cmd + ["--out", str(jpeg), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "is not an HDF5 file" in err and len(err.strip().splitlines()) == 1
    # extract over an image of its own folder: that image is an input, and the message says so first
    assert main(["extract", "--images", str(tmp_path), "--out", str(jpeg), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "is the input image 'b.jpg'" in err and len(err.strip().splitlines()) == 1
    assert jpeg.read_bytes() == before and not parts_dir(jpeg).exists()


def test_symlinked_output_locks_and_replaces_its_target_and_stays_a_link(images, features, tmp_path):
    import shutil as _shutil

    from lightgluestick.durable import OutputLock, lock_path

    root, names = images
    target = tmp_path / "store" / "target.h5"
    target.parent.mkdir()
    _shutil.copyfile(features[0], target)
    link = tmp_path / "link.h5"
    link.symlink_to(target)
    with OutputLock(link) as lock:
        assert lock.path == lock_path(target) and lock.path.exists()
        assert not lock_path(link).exists()
    (tmp_path / "one.txt").write_text(names[0] + "\n")
    other = dict(OPTS, max_keypoints=64)  # another configuration: the complete replace of the target
    assert main(["extract", "--images", str(root), "--image-list", str(tmp_path / "one.txt"), "--out", str(link),
                 "--overwrite", "--num-workers", "0", "--max-keypoints", "64", "--max-lines", "40",
                 "--resize", "320", "--device", "cpu"]) == 0
    assert link.is_symlink() and os.readlink(link) == str(target)
    data, attrs = _read_all(target)
    assert list(data) == [names[0]] and json.loads(attrs["config"])["frontend"]["max_keypoints"] == other["max_keypoints"]
    assert not parts_dir(link).exists() and not parts_dir(target).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.h5", "one.txt", "store"]


def test_a_changed_image_is_extracted_again_and_its_pairs_matched_again(images, tmp_path, capsys):
    import shutil as _shutil

    src, names = images
    root = tmp_path / "imgs"
    root.mkdir()
    for n in names[:3]:
        _shutil.copy2(src / n, root / n)
    out, matches = tmp_path / "f.h5", tmp_path / "m.h5"
    r1 = extract_features(root, out, num_workers=0, progress=False, **OPTS)
    assert sorted(r1.extracted) == sorted(names[:3]) and r1.changed == []
    with h5py.File(out, "r") as f:
        assert str(f[names[0]].attrs["image_fingerprint"]).startswith(f"{(root / names[0]).stat().st_size}:")
    match_pairs(out, "exhaustive", matches, device="cpu", progress=False)
    os.utime(root / names[1])  # touched, the same bytes: kept
    _shutil.copyfile(src / names[4], root / names[0])  # another picture under the same name
    r2 = extract_features(root, out, num_workers=0, progress=False, **OPTS)
    assert r2.extracted == [names[0]] and r2.changed == [names[0]] and sorted(r2.skipped) == sorted(names[1:3])
    assert main(["match-pairs", "--features", str(out), "--pairs", "exhaustive", "--out", str(matches),
                 "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert "matched 2 pair(s)" in printed and "2 matched again: their features changed" in printed


def test_small_shared_memory_falls_back_to_decoding_in_process(images, tmp_path, monkeypatch, capsys):
    import shutil as _shutil

    from torch.utils.data import DataLoader

    from lightgluestick.collection import extract as extract_mod

    real = _shutil.disk_usage

    def disk_usage(path):  # a container's 64 MB /dev/shm
        if str(path) == extract_mod.SHM_DIR:
            return real(path)._replace(free=64 << 20)
        return real(path)

    monkeypatch.setattr(extract_mod.shutil, "disk_usage", disk_usage)
    monkeypatch.setattr(extract_mod.os.path, "isdir", lambda p, _isdir=os.path.isdir: p == extract_mod.SHM_DIR or _isdir(p))
    made = []

    def loader(*a, **k):
        made.append(k["num_workers"])
        return DataLoader(*a, **k)

    monkeypatch.setattr(extract_mod, "DataLoader", loader)

    root, names = images
    (tmp_path / "one.txt").write_text(names[0] + "\n")
    assert main(["extract", "--images", str(root), "--image-list", str(tmp_path / "one.txt"), "--out",
                 str(tmp_path / "f.h5"), "--num-workers", "2", "--resize", "1280", "--max-keypoints", "128",
                 "--max-lines", "40", "--device", "cpu"]) == 0
    err = capsys.readouterr().err
    assert made == [0]
    warned = [line for line in err.splitlines() if "warning" in line]
    assert len(warned) == 1 and "/dev/shm" in warned[0] and "--num-workers 0" in warned[0]
    roomy = extract_mod.FrontendConfig(resize=320)
    assert extract_mod.workers_that_fit(2, roomy) == 2  # 64 MiB hold two workers' 320 px images


def test_summaries_show_names_escaped():
    from lightgluestick.collection import failure_summary
    from lightgluestick.collection.names import describe_names

    line = failure_summary({"a\nb.jpg": "cannot decode"})
    assert "\n" not in line and "'a\\nb.jpg'" in line
    assert describe_names(["x\ry.jpg"]) == "'x\\ry.jpg'"
# ==== one writer per output, matches bound to their features, checked reads, full disks, pairs and image names ===

def _wait_for(pred, proc, seconds=240):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and proc.poll() is None:
        if pred():
            return True
        time.sleep(0.01)
    return False


HOLDER = """
import sys, time
from lightgluestick.collection.store import H5Store
store = H5Store(sys.argv[1], "lightgluestick-matches-v1", {"any": 1}, marker="matches0")
print("holding", flush=True)
time.sleep(600)
"""


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    feats = write_features(tmp_path / "features.h5", feature_scene(3))
    out = tmp_path / "matches.h5"
    script = tmp_path / "hold_output.py"
    script.write_text(HOLDER)
    holder = subprocess.Popen([sys.executable, str(script), str(out)], env=subprocess_env(), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "holding"
        r = run_module(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out", out, "--device", "cpu"])
        assert r.returncode == 2, (r.returncode, r.stderr)
        err = r.stderr.strip()
        assert len(err.splitlines()) == 1 and "being written by another process" in err
        assert f"pid {holder.pid} on {os.uname().nodename}" in err and "hold_output.py" in err
        assert not out.exists()
        # extract is refused the same way (the same lock rule for every output)
        from lightgluestick.paths import DEMO_PAIR

        images = tmp_path / "images"
        images.mkdir()
        shutil.copyfile(DEMO_PAIR[0], images / "a.jpg")
        r2 = run_module(["extract", "--images", images, "--out", out, "--device", "cpu"])
        assert r2.returncode == 2 and "being written by another process" in r2.stderr, r2.stderr
    finally:
        holder.kill()
        holder.wait()
    # the lock dies with its holder (kill -9 included): the next run goes through
    r = run_module(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out", out, "--device", "cpu"])
    assert r.returncode == 0, r.stderr
    assert len(read_datasets(out)) == 3


def test_changed_features_are_matched_again_and_refused_downstream(tmp_path, capsys):
    scene = feature_scene(3)
    feats = write_features(tmp_path / "features.h5", scene)
    out = tmp_path / "matches.h5"
    r1 = match_pairs(feats, "exhaustive", out, device="cpu", progress=False)
    assert len(r1.matched) == 3
    stale = tmp_path / "stale.h5"
    shutil.copyfile(out, stale)

    # v1 changes (extract --overwrite after the image changed): 30 nodes instead of 48
    scene["v1.jpg"] = feature_image(30, seed=11)
    write_features(feats, scene)
    r2 = match_pairs(feats, "exhaustive", out, device="cpu", progress=False)
    assert sorted(r2.matched) == [("v0.jpg", "v1.jpg"), ("v1.jpg", "v2.jpg")]
    assert r2.redone == r2.matched and r2.already == [("v0.jpg", "v2.jpg")]
    data = read_datasets(out)
    assert len(data) == 3
    assert data[names_to_pair("v0.jpg", "v1.jpg")]["matches0"].max() < 30
    assert data[names_to_pair("v1.jpg", "v2.jpg")]["matches0"].shape == (30,)
    from lightgluestick.collection.checks import keypoints_fingerprint

    with h5py.File(out, "r") as f:  # per image: the node count and a hash of the keypoints
        g = f[names_to_pair("v0.jpg", "v1.jpg")]
        assert g.attrs["fingerprint0"] == keypoints_fingerprint(scene["v0.jpg"]["datasets"]["keypoints"])
        assert g.attrs["fingerprint0"].startswith("48:") and g.attrs["fingerprint1"].startswith("30:")

    # the stale file is refused by to-colmap, verified or not, naming the pair and the image
    pytest.importorskip("pycolmap")
    for extra in ([], ["--no-verify"]):
        code, _, err = main_out_err(["to-colmap", "--features", feats, "--matches", stale, "--database",
                                     tmp_path / "db.db", "--min-matches", "1"] + extra, capsys)
        assert code == 2 and "matched on other features of 'v1.jpg'" in err, err
        assert not (tmp_path / "db.db").exists()


def test_hloc_inputs_are_checked():
    from lightgluestick.collection.checks import check_hloc_view

    kp = torch.rand(1, 10, 2) * 100
    good = {"keypoints0": kp, "descriptors0": torch.rand(1, 128, 10), "lines_junc_idx0": torch.tensor([[[0.0, 1.0]]])}
    check_hloc_view(good, 0)
    with pytest.raises(ValueError, match="lines_junc_idx0.*shape 1x1x3"):
        check_hloc_view({**good, "lines_junc_idx0": torch.zeros(1, 1, 3)}, 0)
    with pytest.raises(ValueError, match="lines_junc_idx0.*outside the 10 keypoints0"):
        check_hloc_view({**good, "lines_junc_idx0": torch.tensor([[[0.0, 1e6]]])}, 0)
    with pytest.raises(ValueError, match="keypoints0.*NaN"):
        check_hloc_view({**good, "keypoints0": torch.full((1, 10, 2), float("nan"))}, 0)


def _colmap_scene(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    scene = feature_scene(2)
    for n in scene:
        (images / n).write_bytes(b"JPEG bytes of " + n.encode())
    feats = write_features(tmp_path / "features.h5", scene)
    m = tmp_path / "matches.h5"
    match_pairs(feats, "exhaustive", m, device="cpu", progress=False)
    return images, feats, m


def test_outputs_onto_inputs_are_refused_with_overwrite_too(tmp_path, capsys):
    pytest.importorskip("pycolmap")
    images, feats, m = _colmap_scene(tmp_path)
    before = (images / "v0.jpg").read_bytes()
    code, _, err = main_out_err(["to-colmap", "--features", feats, "--matches", m, "--database", images / "v0.jpg",
                                 "--images", images, "--overwrite", "--min-matches", "1"], capsys)
    assert code == 2 and "refusing to overwrite an input" in err and "--overwrite" not in err, err
    assert (images / "v0.jpg").read_bytes() == before

    pairs = tmp_path / "pairs.txt"
    pairs.write_text("v0.jpg v1.jpg\n")
    for args in (["--overwrite"], []):
        code, _, err = main_out_err(["match-pairs", "--features", feats, "--pairs", pairs, "--out", pairs,
                                     "--device", "cpu"] + args, capsys)
        assert code == 2 and "is the pairs file" in err and "--overwrite" not in err, err
        assert pairs.read_text() == "v0.jpg v1.jpg\n"

    lst = tmp_path / "list.txt"
    lst.write_text("v0.jpg\n")
    code, _, err = main_out_err(["extract", "--images", images, "--image-list", lst, "--out", lst, "--overwrite"], capsys)
    assert code == 2 and "is the image list" in err and "--overwrite" not in err, err
    assert lst.read_text() == "v0.jpg\n"
    link = tmp_path / "elsewhere.h5"  # a hard link to an input image, outside the images folder
    os.link(images / "v1.jpg", link)
    code, _, err = main_out_err(["extract", "--images", images, "--out", link, "--overwrite"], capsys)
    assert code == 2 and "is the input image 'v1.jpg'" in err, err
    assert (images / "v1.jpg").read_bytes() == b"JPEG bytes of v1.jpg"


def test_kill_9_during_overwrite_keeps_the_previous_output(tmp_path):
    scene = feature_scene(6, nodes=400)
    feats = write_features(tmp_path / "features.h5", scene)
    out = tmp_path / "matches.h5"
    first = tmp_path / "first.txt"
    first.write_text("v4.jpg v5.jpg\n")  # the last pair of the exhaustive order
    match_pairs(feats, first, out, device="cpu", progress=False)
    old = out.read_bytes()
    cmd = ["match-pairs", "--features", feats, "--out", out, "--device", "cpu", "--batch-size", "1",
           "--pairs", "exhaustive"]
    proc = subprocess.Popen([sys.executable, "-m", "lightgluestick"] + [str(c) for c in cmd + ["--overwrite"]],
                            env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    parts = parts_dir(out)
    started = _wait_for(lambda: parts.is_dir() and any(p.name.startswith("part_") for p in parts.iterdir()), proc)
    assert started and proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert out.read_bytes() == old  # the previous output, whole and unchanged
    stored = sum(1 for p in parts.iterdir() if p.name.startswith("part_"))
    assert 1 <= stored < 15
    # the rerun (without --overwrite) finishes the replacement: the parts are kept, the old file's pair
    # (v4, v5: not yet reached) is not taken as done
    r = run_module(cmd)
    assert r.returncode == 0, r.stderr
    assert f"matched {15 - stored} pair(s)" in r.stdout and f"{stored} already in the file" in r.stdout, r.stdout
    assert len(read_datasets(out)) == 15 and not parts.exists()


@pytest.mark.parametrize("edit,needle", [
    (lambda g: g.__delitem__("descriptors"), "group 'v1.jpg', key 'descriptors': missing"),
    (lambda g: g.attrs.__delitem__("matcher_image_size"), "key 'attribute matcher_image_size': missing"),
    (lambda g: g["lines_junc_idx"].__setitem__((0, 0), 10 ** 6), "key 'lines_junc_idx': indices in [1, 1000000]"),
    (lambda g: (g.__delitem__("lines_junc_idx"), g.create_dataset("lines_junc_idx", data=np.zeros((4, 3), np.int32))),
     "key 'lines_junc_idx': shape 4x3, expected ?x2"),
    (lambda g: g["matcher_keypoints"].__setitem__((3, 0), np.nan), "key 'matcher_keypoints': holds NaN"),
])
def test_match_pairs_reads_checked_features(tmp_path, capsys, edit, needle):
    feats = write_features(tmp_path / "features.h5", feature_scene(2))
    with h5py.File(feats, "a") as f:
        edit(f["v1.jpg"])
    code, _, err = main_out_err(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out",
                                 tmp_path / "m.h5", "--device", "cpu"], capsys)
    assert code == 2 and needle in err and str(feats) in err, err
    assert len(err.strip().splitlines()) == 1


def test_full_disk_during_match_pairs_names_the_path_and_keeps_the_output(tmp_path):
    feats = write_features(tmp_path / "features.h5", feature_scene(4, nodes=400))
    out = tmp_path / "matches.h5"
    first = tmp_path / "first.txt"
    first.write_text("v0.jpg v1.jpg\n")
    match_pairs(feats, first, out, device="cpu", progress=False)
    old = out.read_bytes()
    r = run_module(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out", out, "--device", "cpu"],
                   limit_bytes=4096)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    err = [line for line in r.stderr.splitlines() if line.startswith("lightgluestick")]  # not the progress bar
    assert len(err) == 1 and "cannot write" in err[0] and str(tmp_path) in err[0] and "File too large" in err[0], err
    assert "internal error" not in r.stderr and "Traceback" not in r.stderr
    assert out.read_bytes() == old
    r = run_module(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out", out, "--device", "cpu"])
    assert r.returncode == 0 and len(read_datasets(out)) == 6, r.stderr


@pytest.mark.parametrize("text", ["", "# only a comment\n\n   \n"])
def test_empty_pairs_file_is_an_error(tmp_path, capsys, text):
    feats = write_features(tmp_path / "features.h5", feature_scene(2))
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(text)
    code, _, err = main_out_err(["match-pairs", "--features", feats, "--pairs", pairs, "--out", tmp_path / "m.h5",
                                 "--device", "cpu"], capsys)
    assert code == 2 and "names no pair" in err and str(pairs) in err, err
    assert not (tmp_path / "m.h5").exists()


def test_extract_names_what_it_passes_over(tmp_path, capsys, data_dir):
    src = sorted((data_dir / "line_images" / "images").glob("*_entry-P10_*.jpg"))
    if not src:
        pytest.skip("entry-P10 images not found")
    images = tmp_path / "images"
    images.mkdir()
    shutil.copyfile(src[0], images / "a.jpg")
    (images / "folder.jpg").mkdir()
    os.symlink("loop.jpg", images / "loop.jpg")
    code, _, err = main_out_err(["extract", "--images", images, "--out", tmp_path / "f.h5", "--device", "cpu",
                                 "--resize", "320", "--max-keypoints", "64", "--max-lines", "20", "--num-workers", "0"],
                                capsys)
    assert code == 0, err
    assert "'folder.jpg' (a folder, not an image file)" in err and "'loop.jpg' (a symbolic link that loops)" in err
    assert list(read_datasets(tmp_path / "f.h5")) == ["a.jpg"]

# ==== end of the output, feature-binding and input-check tests of the collection commands ===


def test_names_with_spaces_are_read_and_shown_whole(tmp_path, capsys):
    """An image list line is the name whole (an hloc row with intrinsics: its first field); a pairs file takes
    tab-separated names with spaces; a missing listed name is shown whole, a newline in it escaped."""
    from lightgluestick.collection.names import image_names, read_image_list

    root = tmp_path / "imgs"
    root.mkdir()
    lst = tmp_path / "list.txt"
    lst.write_text("a b.jpg\nq.jpg SIMPLE_RADIAL 640 480 500 320 240 0.1\n  c  d.png  \n")
    assert read_image_list(lst) == ["a b.jpg", "q.jpg", "c  d.png"]
    with pytest.raises(ValueError, match=r"names 3 file\(s\) not in .*'a b\.jpg', 'q\.jpg', 'c  d\.png'"):
        image_names(root, lst)
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("a b.jpg\tc d.jpg\nx.jpg y.jpg\n")
    assert read_pairs(pairs) == [("a b.jpg", "c d.jpg"), ("x.jpg", "y.jpg")]
    pairs.write_text("a b.jpg c.jpg\n")
    with pytest.raises(ValueError, match=r"line 1: .*tab\), got 'a b\.jpg c\.jpg'"):
        read_pairs(pairs)
    code = main(["extract", "--images", str(root), "--image-list", str(lst), "--out", str(tmp_path / "f.h5")] + CLI_OPTS)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "'a b.jpg'" in err[0] and "'c  d.png'" in err[0], err
