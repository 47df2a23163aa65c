"""Image collections to COLMAP: ``to-colmap`` and ``reconstruct``.

Most tests use hand-made ``features.h5`` / ``matches.h5`` of a synthetic scene (known 3D points seen by
known cameras), so that they are fast and every figure has a known answer; one test runs the real chain on
four entry-P10 views."""

from __future__ import annotations

import json
import re
import sqlite3
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

h5py = pytest.importorskip("h5py")
pycolmap = pytest.importorskip("pycolmap")

from _cli_run import main_out_err, run_module  # noqa: E402  (after importorskip)
from _features_h5 import FEATURES_CONFIG, feature_scene, write_features  # noqa: E402  (after importorskip)

from lightgluestick.cli import main  # noqa: E402  (after importorskip)
from lightgluestick.collection import (  # noqa: E402  (after importorskip)
    FEATURES_FORMAT,
    MATCHES_FORMAT,
    match_pairs,  # noqa: E402  (after importorskip)
    names_to_pair,
)
from lightgluestick.collection.colmap import (  # noqa: E402  (after importorskip)
    COLMAP_MAX_NUM_IMAGES,
    ColmapConfig,
    colmap_pair_id,
    import_pycolmap,
    point_matches,
    reconstruct,
    to_colmap,
)

W, H, F = 640, 480, 500.0
CONFIG = {"frontend": {"features": "aliked", "max_keypoints": 64}, "descriptor_dim": 128}


def _scene(n_views: int = 4, n_points: int = 300, seed: int = 0):
    """Keypoints (ours: pixel centre (0, 0)) of ``n_points`` 3D points seen by ``n_views`` pinhole cameras
    (focal F, principal point at COLMAP's image centre), each image's rows shuffled and 20 unmatched
    points added; returns ``(keypoints per view, point index of each row per view (-1 = clutter))``."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.5, 1.5, (n_points, 3))  # a cube of points about the origin
    kps, ids = [], []
    for v in range(n_views):
        a = np.deg2rad(12.0 * v)  # cameras on a circle of radius 7 about the cube, looking at its centre
        R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
        t = np.array([0.0, 0.0, 7.0])
        Xc = X @ R.T + t
        colmap_xy = F * Xc[:, :2] / Xc[:, 2:] + np.array([W / 2, H / 2])  # COLMAP: first pixel centre 0.5
        ours = colmap_xy - 0.5
        clutter = rng.uniform([0, 0], [W - 1, H - 1], (20, 2))
        pts = np.concatenate([ours, clutter])
        pid = np.concatenate([np.arange(n_points), -np.ones(20, int)])
        order = rng.permutation(len(pts))
        kps.append(pts[order].astype(np.float32))
        ids.append(pid[order])
    return kps, ids


def _write_features(path: Path, names, kps, config=CONFIG, failed=()):
    with h5py.File(path, "w") as f:
        f.attrs["format"] = FEATURES_FORMAT
        f.attrs["config"] = json.dumps(config, sort_keys=True)
        for n, kp in zip(names, kps, strict=True):
            g = f.create_group(n)
            g.create_dataset("keypoints", data=kp)
            g.create_dataset("image_size", data=np.array([W, H], np.int32))
        for n in failed:
            f.create_group(n).attrs["error"] = "cannot decode"


def _matches0(ids0, ids1):
    where = {int(p): k for k, p in enumerate(ids1) if p >= 0}
    return np.array([where.get(int(p), -1) if p >= 0 else -1 for p in ids0], np.int32)


def _write_matches(path: Path, pairs, config=CONFIG):
    """``pairs``: ``[(name0, name1, matches0)]``."""
    with h5py.File(path, "w") as f:
        f.attrs["format"] = MATCHES_FORMAT
        f.attrs["config"] = json.dumps({"features": config, "matcher": {}}, sort_keys=True)
        for a, b, m in pairs:
            g = f.create_group(names_to_pair(a, b))
            g.create_dataset("matches0", data=m)
            g.create_dataset("matching_scores0", data=(m >= 0).astype(np.float32))
            g.attrs["name0"], g.attrs["name1"] = a, b


@pytest.fixture()
def scene(tmp_path):
    """features.h5 / matches.h5 of four synthetic views (names 'v0.jpg'...; 'sub/v3.jpg' in a subfolder);
    the pair of v2 and v1 is stored as 'v2.jpg/v1.jpg' (name0 has the larger COLMAP image id)."""
    names = ["v0.jpg", "v1.jpg", "v2.jpg", "sub/v3.jpg"]
    kps, ids = _scene(len(names))
    pairs = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            a, b = (j, i) if (i, j) == (1, 2) else (i, j)
            pairs.append((names[a], names[b], _matches0(ids[a], ids[b])))
    _write_features(tmp_path / "features.h5", names, kps)
    _write_matches(tmp_path / "matches.h5", pairs)
    return tmp_path, names, kps, pairs


def _blob_rows(con, table, key, value):
    row = con.execute(f"SELECT rows, cols, data FROM {table} WHERE {key} = ?", (value,)).fetchone()
    return row


# ---- pure helpers -------------------------------------------------------------------------------------
def test_pair_id_and_point_matches():
    assert COLMAP_MAX_NUM_IMAGES == 2**31 - 1
    assert colmap_pair_id(3, 7) == colmap_pair_id(7, 3) == 3 * 2147483647 + 7
    assert pycolmap.image_pair_to_pair_id(7, 3) == colmap_pair_id(7, 3)  # COLMAP's own function agrees
    m = point_matches(np.array([-1, 4, -1, 0, 2], np.int32))
    assert m.dtype == np.uint32 and m.tolist() == [[1, 4], [3, 0], [4, 2]]
    assert point_matches(np.full(3, -1, np.int32)).shape == (0, 2)


# ---- the database read back ---------------------------------------------------------------------------
def test_database_keypoints_shifted_and_pair_ids(scene):
    d, names, kps, pairs = scene
    rep = to_colmap(d / "features.h5", d / "matches.h5", d / "db.db", progress=False, verify=False)
    assert (rep.images, rep.cameras, rep.pairs, rep.verified) == (4, 1, 6, None)
    assert rep.keypoints == sum(len(k) for k in kps)
    con = sqlite3.connect(str(d / "db.db"))
    ids = dict(con.execute("SELECT name, image_id FROM images").fetchall())
    assert ids == {n: k + 1 for k, n in enumerate(sorted(names))}  # sorted names -> ids 1..4
    for n, kp in zip(names, kps, strict=True):
        rows, cols, data = _blob_rows(con, "keypoints", "image_id", ids[n])
        got = np.frombuffer(data, np.float32).reshape(rows, cols)
        assert got.shape == (len(kp), 2)
        np.testing.assert_array_equal(got, kp + np.float32(0.5))  # COLMAP: first pixel centre at (0.5, 0.5)
    stored = {pid: (r, c, blob) for pid, r, c, blob in con.execute("SELECT pair_id, rows, cols, data FROM matches")}
    assert len(stored) == len(pairs)
    for a, b, m0 in pairs:
        ia, ib = ids[a], ids[b]
        pid = min(ia, ib) * 2147483647 + max(ia, ib)
        r, c, blob = stored[pid]
        got = np.frombuffer(blob, np.uint32).reshape(r, c)
        expect = point_matches(m0)
        if ia > ib:  # COLMAP keeps the smaller image id's keypoints in the first column
            expect = expect[:, ::-1]
        got = got[np.lexsort(got.T[::-1])]
        expect = expect[np.lexsort(expect.T[::-1])]
        np.testing.assert_array_equal(got, expect)
    # one camera (same size, no EXIF): SIMPLE_RADIAL, focal 1.2 * max(W, H), principal point the centre
    model, w, h, params, prior = con.execute(
        "SELECT model, width, height, params, prior_focal_length FROM cameras").fetchone()
    assert (w, h, prior) == (W, H, 0)
    np.testing.assert_allclose(np.frombuffer(params, np.float64), [1.2 * W, W / 2, H / 2, 0.0])
    con.close()


def test_verified_and_mapped_synthetic_scene(scene):
    d, names, kps, _ = scene
    rep = to_colmap(d / "features.h5", d / "matches.h5", d / "db.db", progress=False)
    assert rep.verified == 6
    with pycolmap.Database.open(str(d / "db.db")) as db:
        _, geoms = db.read_two_view_geometries()
        assert len(geoms) == 6 and all(len(g.inlier_matches) >= 250 for g in geoms)  # 300 true matches each
    models = pycolmap.incremental_mapping(str(d / "db.db"), str(d), str(d / "sparse"))
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    assert rec.num_reg_images() == 4
    assert rec.compute_mean_reprojection_error() < 0.05  # exact projections: only the solver's residual


def test_camera_modes_and_exif_focal(tmp_path):
    from PIL import Image
    from PIL.ExifTags import IFD

    kps, ids = _scene(3)
    names = ["a.jpg", "b.jpg", "c.jpg"]
    img = tmp_path / "img"
    img.mkdir()
    for n in names:
        Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(img / n)
    ex = Image.Exif()
    ex.get_ifd(IFD.Exif)[0xA405] = 35  # FocalLengthIn35mmFilm = 35 mm (and no sensor size)
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(img / "c.jpg", exif=ex)
    _write_features(tmp_path / "f.h5", names, kps)
    _write_matches(tmp_path / "m.h5", [(names[0], names[1], _matches0(ids[0], ids[1])),
                                       (names[1], names[2], _matches0(ids[1], ids[2]))])
    rep = to_colmap(tmp_path / "f.h5", tmp_path / "m.h5", tmp_path / "auto.db", image_dir=img, progress=False,
                    verify=False)
    assert (rep.cameras, rep.exif_focal) == (2, 1)  # a, b share one camera; c has its own EXIF focal
    with pycolmap.Database.open(str(tmp_path / "auto.db")) as db:
        cams = {im.name: db.read_camera(im.camera_id) for im in db.read_all_images()}
    assert cams["a.jpg"].camera_id == cams["b.jpg"].camera_id != cams["c.jpg"].camera_id
    diag = np.hypot(W, H)
    assert cams["c.jpg"].has_prior_focal_length and not cams["a.jpg"].has_prior_focal_length
    # COLMAP's reader: f = f35 / 43.27 mm (the 35 mm film diagonal, rounded) * the image diagonal in px
    np.testing.assert_allclose(cams["c.jpg"].focal_length, 35 / 43.27 * diag, rtol=1e-6)
    for mode, n_cams in (("per_image", 3), ("single", 1)):
        rep = to_colmap(tmp_path / "f.h5", tmp_path / "m.h5", tmp_path / f"{mode}.db", progress=False,
                        verify=False, camera_mode=mode, camera_model="pinhole")
        assert rep.cameras == n_cams
        with pycolmap.Database.open(str(tmp_path / f"{mode}.db")) as db:
            assert {c.model_name for c in db.read_all_cameras()} == {"PINHOLE"}


# ---- bad input ---------------------------------------------------------------------------------------
def test_bad_inputs_are_named(scene, capsys):
    d, names, kps, pairs = scene
    f, m = d / "features.h5", d / "matches.h5"
    to_colmap(f, m, d / "db.db", progress=False, verify=False)
    before = (d / "db.db").read_bytes()
    with pytest.raises(ValueError, match="exists: pass --overwrite"):
        to_colmap(f, m, d / "db.db", progress=False)
    assert (d / "db.db").read_bytes() == before  # untouched
    assert main(["to-colmap", "--features", str(f), "--matches", str(m), "--database", str(d / "db.db")]) == 2
    assert "exists: pass --overwrite" in capsys.readouterr().err
    # matches of features from another configuration
    other = dict(CONFIG, frontend={"features": "aliked", "max_keypoints": 32})
    _write_matches(d / "other.h5", pairs, config=other)
    with pytest.raises(ValueError, match="another configuration.*max_keypoints"):
        to_colmap(f, d / "other.h5", d / "x.db", progress=False)
    # a pair naming an image the features file lacks
    _write_matches(d / "ghost.h5", pairs + [("v0.jpg", "ghost.jpg", pairs[0][2])])
    with pytest.raises(ValueError, match="not in the features file.*ghost.jpg"):
        to_colmap(f, d / "ghost.h5", d / "x.db", progress=False)
    # no pair with enough matches
    _write_matches(d / "empty.h5", [(a, b, np.full_like(m0, -1)) for a, b, m0 in pairs])
    with pytest.raises(ValueError, match="nothing for COLMAP to reconstruct"):
        to_colmap(f, d / "empty.h5", d / "x.db", progress=False)
    # images folder without the features' images
    with pytest.raises(ValueError, match="not in .*v0.jpg"):
        to_colmap(f, m, d / "x.db", image_dir=d, progress=False)
    # not a matches file
    with pytest.raises(ValueError, match="not a matches file"):
        to_colmap(f, f, d / "x.db", progress=False)
    assert not (d / "x.db").exists()
    assert not [p for p in d.iterdir() if p.name.startswith(".")]  # no temporary left behind
    with pytest.raises(ValueError, match="unknown COLMAP camera model"):
        to_colmap(f, m, d / "x.db", progress=False, camera_model="NOPE")


def test_cli_to_colmap_and_reconstruct_refusals(scene, capsys):
    d, names, _, _ = scene
    args = ["to-colmap", "--features", str(d / "features.h5"), "--matches", str(d / "matches.h5"),
            "--database", str(d / "cli.db")]
    assert main(args + ["--no-verify", "--camera-mode", "per_image"]) == 0
    assert "wrote 4 image(s), 4 camera(s)" in capsys.readouterr().out
    assert main(args + ["--overwrite"]) == 0
    printed = capsys.readouterr().out
    assert "wrote 4 image(s), 1 camera(s)" in printed and "6 pair(s) with" in printed and "6 verified" in printed
    with pycolmap.Database.open(str(d / "cli.db")) as db:
        assert db.num_verified_image_pairs() == 6 and db.num_cameras() == 1
    # reconstruct refuses an existing database (before any work) and an output that is a file
    (d / "rec").mkdir()
    (d / "rec" / "database.db").write_bytes(b"")
    with pytest.raises(ValueError, match="database.db' exists: pass --overwrite"):
        reconstruct(d, d / "rec")
    assert not (d / "rec" / "features.h5").exists()
    assert main(["reconstruct", "--images", str(d), "--out", str(d / "features.h5")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_failed_images_left_out(tmp_path):
    kps, ids = _scene(3)
    names = ["a.jpg", "b.jpg", "c.jpg"]
    _write_features(tmp_path / "f.h5", names, kps, failed=["broken.jpg"])
    _write_matches(tmp_path / "m.h5", [(names[0], names[1], _matches0(ids[0], ids[1])),
                                       (names[1], names[2], _matches0(ids[1], ids[2]))])
    rep = to_colmap(tmp_path / "f.h5", tmp_path / "m.h5", tmp_path / "db.db", progress=False, verify=False)
    assert rep.images == 3 and list(rep.failed) == ["broken.jpg"] and rep.names == names


def test_missing_pycolmap_is_explained(monkeypatch):
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    with pytest.raises(ImportError, match=r'pip install "\.\[sfm\]"'):
        import_pycolmap()
    with pytest.raises(ImportError, match="sfm"):
        ColmapConfig().validate()


# ---- the real chain ------------------------------------------------------------------------------------
@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.slow
def test_reconstruct_four_views(data_dir, tmp_path, capsys):
    """extract -> exhaustive pairs -> match-pairs -> to-colmap -> mapping on four entry-P10 views (640x427)."""
    root = data_dir / "line_images" / "images"
    names = sorted(p.name for p in root.glob("*_entry-P10_*.jpg"))[:4]
    if len(names) < 4:
        pytest.skip("entry-P10 images not found")
    (tmp_path / "list.txt").write_text("\n".join(names) + "\n")
    out = tmp_path / "rec"
    args = ["reconstruct", "--images", str(root), "--image-list", str(tmp_path / "list.txt"), "--out", str(out),
            "--max-keypoints", "1024", "--max-lines", "100", "--device", "cpu", "--num-workers", "0",
            "--summary-json", str(tmp_path / "summary.json")]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert re.search(r"\| images registered / total +\| 4 / 4 \|", printed), printed
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["registered"] == s["images"] == 4 and s["points"] > 500
    assert 0 < s["reprojection_error"] < 2.0 and s["track_length"] > 2.0
    for p in ("features.h5", "matches.h5", "database.db", "sparse/0/cameras.bin", "sparse/0/images.bin",
              "sparse/0/points3D.bin"):
        assert (out / p).is_file(), p
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    assert sorted(rec.images[i].name for i in rec.reg_image_ids()) == names
    # a second run without --overwrite is refused (the database exists), the model is kept
    assert main(args) == 2
    assert "exists: pass --overwrite" in capsys.readouterr().err


def test_database_that_is_another_kind_of_file_is_refused_even_with_overwrite(scene, capsys):
    d, _, _, _ = scene
    jpeg = d / "b.jpg"
    jpeg.write_bytes(b"\xff\xd8\xff\xe0" + b"\0" * 64)
    before = jpeg.read_bytes()
    with pytest.raises(ValueError, match="is not a SQLite database.*with or without --overwrite"):
        to_colmap(d / "features.h5", d / "matches.h5", jpeg, progress=False, verify=False, overwrite=True)
    args = ["to-colmap", "--features", str(d / "features.h5"), "--matches", str(d / "matches.h5"),
            "--database", str(jpeg), "--no-verify", "--overwrite"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "not a SQLite database" in err and len(err.strip().splitlines()) == 1
    assert jpeg.read_bytes() == before


def test_unusable_pairs_are_counted_and_named_never_dropped_silently(scene, capsys):
    d, names, _, pairs = scene
    with h5py.File(d / "matches.h5", "a") as f:
        g = f.create_group(names_to_pair(names[0], names[0]))  # a self-pair
        g.create_dataset("matches0", data=np.arange(len(pairs[0][2]), dtype=np.int32))
        g.attrs["name0"] = g.attrs["name1"] = names[0]
        g = f.create_group("lost/pair")  # a pair group that lost its matches
        g.attrs["name0"], g.attrs["name1"] = names[1], names[3]
    rep = to_colmap(d / "features.h5", d / "matches.h5", d / "db.db", progress=False, verify=False)
    assert rep.pairs == 6 and set(rep.dropped) == {names_to_pair(names[0], names[0]), "lost/pair"}
    assert "self-pair" in rep.dropped[names_to_pair(names[0], names[0])] and "matches0" in rep.dropped["lost/pair"]
    assert main(["to-colmap", "--features", str(d / "features.h5"), "--matches", str(d / "matches.h5"),
                 "--database", str(d / "cli.db"), "--no-verify"]) == 0
    out, err = capsys.readouterr()
    assert "2 unusable pair(s) left out" in out
    warned = [line for line in err.splitlines() if "warning" in line]
    assert len(warned) == 1 and "2 pair(s)" in warned[0] and "'lost/pair'" in warned[0] and "self-pair" in warned[0]


def test_matches_that_are_not_one_to_one_are_refused(scene):
    d, names, _, pairs = scene
    a, b, m0 = pairs[0]
    many = m0.copy()
    hit = np.flatnonzero(many >= 0)[:3]
    many[hit] = many[hit[0]]  # three keypoints of image 0 on one keypoint of image 1
    _write_matches(d / "many.h5", [(a, b, many)] + pairs[1:])
    with pytest.raises(ValueError, match=r"matches0': not one-to-one: 1 keypoint\(s\) of image 1.*3 times"):
        to_colmap(d / "features.h5", d / "many.h5", d / "x.db", progress=False, verify=False)
    assert not (d / "x.db").exists()
# ==== to-colmap and reconstruct: foreign matches, outputs onto inputs, checks before work, checked reads, full disk ===

def test_out_of_range_matches_without_fingerprints_are_refused_not_a_crash(tmp_path):
    """A foreign matches.h5 (no fingerprints) with node indices past the image: a refusal naming the key, in a
    subprocess (pycolmap crashed on such indices)."""
    pytest.importorskip("pycolmap")
    feats = write_features(tmp_path / "features.h5", feature_scene(2))
    m = tmp_path / "matches.h5"
    with h5py.File(m, "w") as f:
        f.attrs["format"] = MATCHES_FORMAT
        f.attrs["config"] = json.dumps({"features": FEATURES_CONFIG, "matcher": {}}, sort_keys=True)
        g = f.create_group(names_to_pair("v0.jpg", "v1.jpg"))
        g.create_dataset("matches0", data=np.arange(48, dtype=np.int32) + 1000)
        g.attrs["name0"], g.attrs["name1"] = "v0.jpg", "v1.jpg"
    for extra in ([], ["--no-verify"]):
        r = run_module(["to-colmap", "--features", feats, "--matches", m, "--database", tmp_path / "db.db",
                        "--min-matches", "1"] + extra)
        assert r.returncode == 2, (r.returncode, r.stderr[-500:])
        assert "key 'matches0'" in r.stderr and "outside [-1, 48)" in r.stderr, r.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == ["features.h5", "matches.h5"]


def test_summary_json_onto_an_input_image_refused_before_work(tmp_path, capsys, monkeypatch):
    pytest.importorskip("pycolmap")
    import lightgluestick.collection.reconstruct_cli as rc

    def work(*a, **k):
        raise AssertionError("the reconstruction started before --summary-json was checked")

    monkeypatch.setattr(rc, "reconstruct", work)
    images = tmp_path / "images"
    images.mkdir()
    (images / "a.jpg").write_bytes(b"jpeg")
    code, _, err = main_out_err(["reconstruct", "--images", images, "--out", tmp_path / "rec", "--summary-json",
                                 images / "a.jpg"], capsys)
    assert code == 2 and "refusing to overwrite an input" in err, err
    assert (images / "a.jpg").read_bytes() == b"jpeg"


def test_reconstruct_checks_summary_json_and_image_names_before_work(tmp_path, capsys, monkeypatch):
    pytest.importorskip("pycolmap")
    import lightgluestick.collection.extract as ex
    import lightgluestick.collection.reconstruct_cli as rc
    from lightgluestick.collection.colmap import reconstruct

    def work(*a, **k):
        raise AssertionError("the work started before the checks")

    images = tmp_path / "images"
    images.mkdir()
    for n in ("a.jpg", "b c.jpg"):
        (images / n).write_bytes(b"jpeg")
    monkeypatch.setattr(ex, "extract_features", work)
    import lightgluestick.collection.colmap as cm

    with monkeypatch.context() as m:  # a pycolmap that verifies through a space-separated pairs list only
        m.setattr(cm, "_verifies_without_pairs_file", lambda pycolmap: False)
        with pytest.raises(ValueError, match=r"spaces.*'b c\.jpg'"):
            reconstruct(images, tmp_path / "rec")
    monkeypatch.setattr(rc, "reconstruct", work)
    code, _, err = main_out_err(["reconstruct", "--images", images, "--out", tmp_path / "rec", "--summary-json",
                                 tmp_path / "missing" / "dir" / "s.json"], capsys)
    assert code == 2 and "--summary-json: folder does not exist" in err, err


@pytest.mark.parametrize("edit,needle", [
    (lambda g: g["keypoints"].__setitem__((2, 1), np.nan), "key 'keypoints': holds NaN"),
    (lambda g: g["image_size"].__setitem__(slice(None), 0), "key 'image_size': image size [0, 0] is not positive"),
    (lambda g: g.__delitem__("image_size"), "key 'image_size': missing"),
])
def test_to_colmap_reads_checked_features(tmp_path, capsys, edit, needle):
    pytest.importorskip("pycolmap")
    feats = write_features(tmp_path / "features.h5", feature_scene(2))
    m = tmp_path / "matches.h5"
    match_pairs(feats, "exhaustive", m, device="cpu", progress=False)
    with h5py.File(feats, "a") as f:
        edit(f["v0.jpg"])
    code, _, err = main_out_err(["to-colmap", "--features", feats, "--matches", m, "--database", tmp_path / "d.db",
                                 "--min-matches", "1", "--no-verify"], capsys)
    assert code == 2 and needle in err and "group 'v0.jpg'" in err, err
    assert not (tmp_path / "d.db").exists()


def test_full_disk_during_to_colmap_names_the_database(tmp_path):
    pytest.importorskip("pycolmap")
    feats = write_features(tmp_path / "features.h5", feature_scene(4, nodes=400))
    m = tmp_path / "matches.h5"
    match_pairs(feats, "exhaustive", m, device="cpu", progress=False)
    db = tmp_path / "d.db"
    r = run_module(["to-colmap", "--features", feats, "--matches", m, "--database", db, "--min-matches", "1",
                    "--no-verify"], limit_bytes=16 * 1024)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    assert "cannot write" in r.stderr and str(db) in r.stderr and "internal error" not in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["features.h5", "matches.h5"]

# ==== end of the to-colmap and reconstruct input and output checks ===


def test_names_with_spaces_are_verified_and_mapped(tmp_path):
    """Image names with spaces go through to-colmap's verification and COLMAP's mapping; a pycolmap that
    verifies through a pairs list only refuses them before any work, naming them."""
    from types import SimpleNamespace

    from lightgluestick.collection.colmap import check_verifiable_names

    names = ["a 0.jpg", "a 1.jpg", "b  2.jpg", "sub dir/v 3.jpg"]
    kps, ids = _scene(len(names))
    pairs = [(names[i], names[j], _matches0(ids[i], ids[j])) for i in range(4) for j in range(i + 1, 4)]
    _write_features(tmp_path / "features.h5", names, kps)
    _write_matches(tmp_path / "matches.h5", pairs)
    rep = to_colmap(tmp_path / "features.h5", tmp_path / "matches.h5", tmp_path / "db.db", progress=False)
    assert rep.verified == 6 and rep.names == sorted(names)
    models = pycolmap.incremental_mapping(str(tmp_path / "db.db"), str(tmp_path), str(tmp_path / "sparse"))
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    assert sorted(rec.images[i].name for i in rec.reg_image_ids()) == sorted(names)
    check_verifiable_names(pycolmap, names)  # this pycolmap takes them
    old = SimpleNamespace(__version__="3.10", verify_matches=None)
    with pytest.raises(ValueError, match=r"cannot name images with spaces: 'a 0\.jpg', 'a 1\.jpg', 'b  2\.jpg'"):
        check_verifiable_names(old, names)
    check_verifiable_names(old, ["a.jpg"])


def test_reconstruct_without_a_model_prints_no_nan(tmp_path, capsys, monkeypatch):
    """No image registered: the table says 'none (no model)' (no 'nan'), one error line, exit 1, and the
    summary JSON holds null for the means."""
    from lightgluestick.collection import reconstruct_cli
    from lightgluestick.collection.colmap import ReconstructionSummary

    empty = ReconstructionSummary(out=tmp_path / "rec", images=3, unregistered=["a b.jpg", "c.jpg", "d.jpg"])
    assert "nan" not in empty.table() and empty.table().count("none (no model)") == 3
    monkeypatch.setattr(reconstruct_cli, "reconstruct", lambda *a, **k: empty)
    (tmp_path / "imgs").mkdir()
    code = main(["reconstruct", "--images", str(tmp_path / "imgs"), "--out", str(tmp_path / "rec"),
                 "--summary-json", str(tmp_path / "s.json")])
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert code == 1 and "nan" not in captured.out and "none (no model)" in captured.out
    assert len(err) == 1 and "registered no image" in err[0]
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["registered"] == 0 and s["reprojection_error"] is None
    some = ReconstructionSummary(out=tmp_path, images=2, registered=2, points=0)
    assert "none (no 3D point)" in some.table() and "nan" not in some.table()
