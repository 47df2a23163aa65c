"""Nothing lost, nothing silent, part two: one writer per output, outputs replaced only whole and never
over an input, matches that cannot outlive their features, every check before the work, every reader of
our HDF5 files checked, a full disk named, stored thresholds and the ONNX cache checked.

Most tests use a hand-made ``features.h5`` in extract's layout (random nodes and descriptors, so that no
image has to be decoded); the kill, lock and disk-full cases run real subprocesses (the disk is "full"
through a file-size limit, ``RLIMIT_FSIZE``, with ``SIGXFSZ`` ignored so that a write fails with EFBIG)."""

from __future__ import annotations

import json
import os
import resource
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
cv2 = pytest.importorskip("cv2")

from lightgluestick.cli import main
from lightgluestick.collection import FEATURES_FORMAT, MATCHES_FORMAT, match_pairs, names_to_pair
from lightgluestick.collection.store import parts_dir

REPO = Path(__file__).resolve().parents[1]
CONFIG = {"frontend": {"features": "aliked", "official": False, "max_keypoints": 64}, "descriptor_dim": 128}


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _cli(args, limit_bytes=None, **kw):
    """``python -m lightgluestick ARGS`` in a subprocess; ``limit_bytes``: a file-size limit (a full disk)."""
    def full_disk():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run([sys.executable, "-m", "lightgluestick"] + [str(a) for a in args], env=_env(),
                          capture_output=True, text=True, timeout=300,
                          preexec_fn=full_disk if limit_bytes is not None else None, **kw)


def _image(n: int, seed: int, w: int = 320, h: int = 240, lines: int = 6):
    """One image of extract's layout: ``n`` nodes (the first ``2 * lines`` are junctions), random."""
    rng = np.random.default_rng(seed)
    kp = (rng.random((n, 2)) * [w - 1, h - 1]).astype(np.float32)
    desc = rng.standard_normal((128, n)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=0, keepdims=True)
    ji = np.arange(2 * lines, dtype=np.int32).reshape(lines, 2)
    return {
        "datasets": {
            "keypoints": kp, "descriptors": desc, "scores": rng.random(n).astype(np.float32),
            "image_size": np.array([w, h], np.int32), "lines": kp[ji].astype(np.float32),
            "line_scores": rng.random(lines).astype(np.float32), "lines_junc_idx": ji,
            "matcher_keypoints": kp.copy(), "matcher_image_size": np.array([w, h], np.int32),
        },
        "attrs": {"num_junctions": 2 * lines, "matcher_image_size": np.array([w, h], np.int32),
                  "scale": np.array([1.0, 1.0])},
    }


def _write_features(path: Path, images: dict) -> Path:
    """A features.h5 of ``{name: _image(...)}`` (extract's file attributes)."""
    with h5py.File(path, "w") as f:
        f.attrs["format"] = FEATURES_FORMAT
        f.attrs["config"] = json.dumps(CONFIG, sort_keys=True)
        for name, img in images.items():
            g = f.create_group(name)
            for k, v in img["datasets"].items():
                g.create_dataset(k, data=v)
            for k, v in img["attrs"].items():
                g.attrs[k] = v
    return path


def _scene(n: int = 4, nodes: int = 48):
    return {f"v{i}.jpg": _image(nodes, seed=i) for i in range(n)}


def _read_all(path):
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out.setdefault(obj.parent.name.strip("/"), {})[obj.name.rsplit("/", 1)[1]] = obj[()]
        f.visititems(visit)
    return out


def _wait_for(pred, proc, seconds=240):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and proc.poll() is None:
        if pred():
            return True
        time.sleep(0.01)
    return False


# ---- item 1: the decode guard holds for the largest headers ------------------------------------------

def _png_header(path: Path, w: int, h: int) -> Path:
    """A small PNG whose header says ``w x h`` (grey, 8 bit) with a few rows of data."""
    import struct
    import zlib

    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    data = zlib.compress((b"\0" + b"\0" * w) * 4, 9)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", data) + chunk(b"IEND", b""))
    return path


def test_header_over_pillows_bomb_limit_is_refused_before_decoding(tmp_path, monkeypatch):
    import lightgluestick.io as lio

    p = _png_header(tmp_path / "huge.png", 15000, 15000)  # 225 MP: Pillow raises DecompressionBombError
    assert p.stat().st_size < 100_000

    def decoder_reached(*a, **k):
        raise AssertionError("the image was handed to the decoder")

    monkeypatch.setattr(cv2, "imdecode", decoder_reached)
    with pytest.raises(ValueError, match=r"huge\.png.*225 MP.*refused before decoding"):
        lio.image_size_from_header(p)
    with pytest.raises(ValueError, match="refused before decoding"):
        lio.load_image(p)
    # under the limit of Pillow but over ours (144 MP) is refused by our limit, as before
    q = _png_header(tmp_path / "big.png", 12000, 12000)
    assert lio.image_size_from_header(q) == (12000, 12000)
    with pytest.raises(ValueError, match="over the decoding limit"):
        lio.load_image(q)


# ---- item 2: one writer per output --------------------------------------------------------------------

HOLDER = """
import sys, time
from lightgluestick.collection.store import H5Store
store = H5Store(sys.argv[1], "lightgluestick-matches-v1", {"any": 1}, marker="matches0")
print("holding", flush=True)
time.sleep(600)
"""


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    feats = _write_features(tmp_path / "features.h5", _scene(3))
    out = tmp_path / "matches.h5"
    script = tmp_path / "hold_output.py"
    script.write_text(HOLDER)
    holder = subprocess.Popen([sys.executable, str(script), str(out)], env=_env(), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "holding"
        r = _cli(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out", out, "--device", "cpu"])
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
        r2 = _cli(["extract", "--images", images, "--out", out, "--device", "cpu"])
        assert r2.returncode == 2 and "being written by another process" in r2.stderr, r2.stderr
    finally:
        holder.kill()
        holder.wait()
    # the lock dies with its holder (kill -9 included): the next run goes through
    r = _cli(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out", out, "--device", "cpu"])
    assert r.returncode == 0, r.stderr
    assert len(_read_all(out)) == 3


def test_lock_is_shared_within_a_process_and_removed_by_the_last_holder(tmp_path):
    from lightgluestick.durable import OutputLock, lock_path

    out = tmp_path / "x.h5"
    with OutputLock(out):
        assert lock_path(out).read_text().startswith(f"pid {os.getpid()} on ")
        with OutputLock(out):  # a second holder of this process shares it
            pass
        assert lock_path(out).is_file()
    assert not lock_path(out).exists()


# ---- item 3: matches cannot outlive their features ------------------------------------------------------

def test_changed_features_are_matched_again_and_refused_downstream(tmp_path, capsys):
    scene = _scene(3)
    feats = _write_features(tmp_path / "features.h5", scene)
    out = tmp_path / "matches.h5"
    r1 = match_pairs(feats, "exhaustive", out, device="cpu", progress=False)
    assert len(r1.matched) == 3
    stale = tmp_path / "stale.h5"
    shutil.copyfile(out, stale)

    # v1 changes (extract --overwrite after the image changed): 30 nodes instead of 48
    scene["v1.jpg"] = _image(30, seed=11)
    _write_features(feats, scene)
    r2 = match_pairs(feats, "exhaustive", out, device="cpu", progress=False)
    assert sorted(r2.matched) == [("v0.jpg", "v1.jpg"), ("v1.jpg", "v2.jpg")]
    assert r2.redone == r2.matched and r2.already == [("v0.jpg", "v2.jpg")]
    data = _read_all(out)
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
        code, _, err = _run(["to-colmap", "--features", feats, "--matches", stale, "--database",
                             tmp_path / "db.db", "--min-matches", "1"] + extra, capsys)
        assert code == 2 and "matched on other features of 'v1.jpg'" in err, err
        assert not (tmp_path / "db.db").exists()


def test_out_of_range_matches_without_fingerprints_are_refused_not_a_crash(tmp_path):
    """A foreign matches.h5 (no fingerprints) with node indices past the image: a refusal naming the key, in a
    subprocess (pycolmap crashed on such indices)."""
    pytest.importorskip("pycolmap")
    feats = _write_features(tmp_path / "features.h5", _scene(2))
    m = tmp_path / "matches.h5"
    with h5py.File(m, "w") as f:
        f.attrs["format"] = MATCHES_FORMAT
        f.attrs["config"] = json.dumps({"features": CONFIG, "matcher": {}}, sort_keys=True)
        g = f.create_group(names_to_pair("v0.jpg", "v1.jpg"))
        g.create_dataset("matches0", data=np.arange(48, dtype=np.int32) + 1000)
        g.attrs["name0"], g.attrs["name1"] = "v0.jpg", "v1.jpg"
    for extra in ([], ["--no-verify"]):
        r = _cli(["to-colmap", "--features", feats, "--matches", m, "--database", tmp_path / "db.db",
                  "--min-matches", "1"] + extra)
        assert r.returncode == 2, (r.returncode, r.stderr[-500:])
        assert "key 'matches0'" in r.stderr and "outside [-1, 48)" in r.stderr, r.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == ["features.h5", "matches.h5"]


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


# ---- item 4: an output is never an input -------------------------------------------------------------

def _colmap_scene(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    scene = _scene(2)
    for n in scene:
        (images / n).write_bytes(b"JPEG bytes of " + n.encode())
    feats = _write_features(tmp_path / "features.h5", scene)
    m = tmp_path / "matches.h5"
    match_pairs(feats, "exhaustive", m, device="cpu", progress=False)
    return images, feats, m


def test_outputs_onto_inputs_are_refused_with_overwrite_too(tmp_path, capsys):
    pytest.importorskip("pycolmap")
    images, feats, m = _colmap_scene(tmp_path)
    before = (images / "v0.jpg").read_bytes()
    code, _, err = _run(["to-colmap", "--features", feats, "--matches", m, "--database", images / "v0.jpg",
                         "--images", images, "--overwrite", "--min-matches", "1"], capsys)
    assert code == 2 and "refusing to overwrite an input" in err and "--overwrite" not in err, err
    assert (images / "v0.jpg").read_bytes() == before

    pairs = tmp_path / "pairs.txt"
    pairs.write_text("v0.jpg v1.jpg\n")
    for args in (["--overwrite"], []):
        code, _, err = _run(["match-pairs", "--features", feats, "--pairs", pairs, "--out", pairs,
                             "--device", "cpu"] + args, capsys)
        assert code == 2 and "is the pairs file" in err and "--overwrite" not in err, err
        assert pairs.read_text() == "v0.jpg v1.jpg\n"

    lst = tmp_path / "list.txt"
    lst.write_text("v0.jpg\n")
    code, _, err = _run(["extract", "--images", images, "--image-list", lst, "--out", lst, "--overwrite"], capsys)
    assert code == 2 and "is the image list" in err and "--overwrite" not in err, err
    assert lst.read_text() == "v0.jpg\n"
    link = tmp_path / "elsewhere.h5"  # a hard link to an input image, outside the images folder
    os.link(images / "v1.jpg", link)
    code, _, err = _run(["extract", "--images", images, "--out", link, "--overwrite"], capsys)
    assert code == 2 and "is the input image 'v1.jpg'" in err, err
    assert (images / "v1.jpg").read_bytes() == b"JPEG bytes of v1.jpg"


def test_summary_json_onto_an_input_image_refused_before_work(tmp_path, capsys, monkeypatch):
    pytest.importorskip("pycolmap")
    import lightgluestick.collection.reconstruct_cli as rc

    def work(*a, **k):
        raise AssertionError("the reconstruction started before --summary-json was checked")

    monkeypatch.setattr(rc, "reconstruct", work)
    images = tmp_path / "images"
    images.mkdir()
    (images / "a.jpg").write_bytes(b"jpeg")
    code, _, err = _run(["reconstruct", "--images", images, "--out", tmp_path / "rec", "--summary-json",
                         images / "a.jpg"], capsys)
    assert code == 2 and "refusing to overwrite an input" in err, err
    assert (images / "a.jpg").read_bytes() == b"jpeg"


# ---- item 5: --json replaced whole, never cut short ---------------------------------------------------

def test_json_on_a_full_disk_keeps_the_previous_file(tmp_path):
    from lightgluestick.paths import DEMO_PAIR

    target = tmp_path / "m.json"
    previous = json.dumps({"previous": list(range(3000))})  # a good JSON file, larger than the limit below
    target.write_text(previous)
    r = _cli(["match", DEMO_PAIR[0], DEMO_PAIR[1], "--json", target, "--no-plots", "--device", "cpu",
              "--resize", "320", "--max-keypoints", "128", "--max-lines", "40"], limit_bytes=4096)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and str(target) in err[0] and "File too large" in err[0], err
    assert target.read_text() == previous
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]  # no temporary file left


# ---- item 6: --overwrite keeps the old output until the new one is whole -----------------------------

def test_kill_9_during_overwrite_keeps_the_previous_output(tmp_path):
    scene = _scene(6, nodes=400)
    feats = _write_features(tmp_path / "features.h5", scene)
    out = tmp_path / "matches.h5"
    first = tmp_path / "first.txt"
    first.write_text("v4.jpg v5.jpg\n")  # the last pair of the exhaustive order
    match_pairs(feats, first, out, device="cpu", progress=False)
    old = out.read_bytes()
    cmd = ["match-pairs", "--features", feats, "--out", out, "--device", "cpu", "--batch-size", "1",
           "--pairs", "exhaustive"]
    proc = subprocess.Popen([sys.executable, "-m", "lightgluestick"] + [str(c) for c in cmd + ["--overwrite"]],
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
    r = _cli(cmd)
    assert r.returncode == 0, r.stderr
    assert f"matched {15 - stored} pair(s)" in r.stdout and f"{stored} already in the file" in r.stdout, r.stdout
    assert len(_read_all(out)) == 15 and not parts.exists()


# ---- item 7: everything checkable is checked before the work ------------------------------------------

def test_outputs_checked_before_any_work(tmp_path, capsys, monkeypatch):
    import lightgluestick.pipeline as lp

    def refuse(*a, **k):
        raise AssertionError("a Pipeline was built before the output check")

    monkeypatch.setattr(lp, "Pipeline", refuse)
    from lightgluestick.paths import DEMO_PAIR

    afile = tmp_path / "afile"
    afile.write_text("x")
    code, _, err = _run(["match", DEMO_PAIR[0], DEMO_PAIR[1], "--out", afile / "sub"], capsys)
    assert code == 2 and "is a file, not a folder" in err, err
    code, _, err = _run(["match", DEMO_PAIR[0], DEMO_PAIR[1], "--no-plots", "--json", afile / "m.json"], capsys)
    assert code == 2 and "is a file, not a folder" in err, err
    code, _, err = _run(["extract", "--images", tmp_path, "--out", afile / "f.h5"], capsys)
    assert code == 2 and "is a file, not a folder" in err, err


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
    code, _, err = _run(["reconstruct", "--images", images, "--out", tmp_path / "rec", "--summary-json",
                         tmp_path / "missing" / "dir" / "s.json"], capsys)
    assert code == 2 and "--summary-json: folder does not exist" in err, err


# ---- item 8: hand-edited or foreign HDF5 files ---------------------------------------------------------

@pytest.mark.parametrize("edit,needle", [
    (lambda g: g.__delitem__("descriptors"), "group 'v1.jpg', key 'descriptors': missing"),
    (lambda g: g.attrs.__delitem__("matcher_image_size"), "key 'attribute matcher_image_size': missing"),
    (lambda g: g["lines_junc_idx"].__setitem__((0, 0), 10 ** 6), "key 'lines_junc_idx': indices in [1, 1000000]"),
    (lambda g: (g.__delitem__("lines_junc_idx"), g.create_dataset("lines_junc_idx", data=np.zeros((4, 3), np.int32))),
     "key 'lines_junc_idx': shape 4x3, expected ?x2"),
    (lambda g: g["matcher_keypoints"].__setitem__((3, 0), np.nan), "key 'matcher_keypoints': holds NaN"),
])
def test_match_pairs_reads_checked_features(tmp_path, capsys, edit, needle):
    feats = _write_features(tmp_path / "features.h5", _scene(2))
    with h5py.File(feats, "a") as f:
        edit(f["v1.jpg"])
    code, _, err = _run(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out",
                         tmp_path / "m.h5", "--device", "cpu"], capsys)
    assert code == 2 and needle in err and str(feats) in err, err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("edit,needle", [
    (lambda g: g["keypoints"].__setitem__((2, 1), np.nan), "key 'keypoints': holds NaN"),
    (lambda g: g["image_size"].__setitem__(slice(None), 0), "key 'image_size': image size [0, 0] is not positive"),
    (lambda g: g.__delitem__("image_size"), "key 'image_size': missing"),
])
def test_to_colmap_reads_checked_features(tmp_path, capsys, edit, needle):
    pytest.importorskip("pycolmap")
    feats = _write_features(tmp_path / "features.h5", _scene(2))
    m = tmp_path / "matches.h5"
    match_pairs(feats, "exhaustive", m, device="cpu", progress=False)
    with h5py.File(feats, "a") as f:
        edit(f["v0.jpg"])
    code, _, err = _run(["to-colmap", "--features", feats, "--matches", m, "--database", tmp_path / "d.db",
                         "--min-matches", "1", "--no-verify"], capsys)
    assert code == 2 and needle in err and "group 'v0.jpg'" in err, err
    assert not (tmp_path / "d.db").exists()


# ---- item 9: a full disk is named, the data kept ------------------------------------------------------

def test_full_disk_during_match_pairs_names_the_path_and_keeps_the_output(tmp_path):
    feats = _write_features(tmp_path / "features.h5", _scene(4, nodes=400))
    out = tmp_path / "matches.h5"
    first = tmp_path / "first.txt"
    first.write_text("v0.jpg v1.jpg\n")
    match_pairs(feats, first, out, device="cpu", progress=False)
    old = out.read_bytes()
    r = _cli(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out", out, "--device", "cpu"],
             limit_bytes=4096)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    err = [line for line in r.stderr.splitlines() if line.startswith("lightgluestick")]  # not the progress bar
    assert len(err) == 1 and "cannot write" in err[0] and str(tmp_path) in err[0] and "File too large" in err[0], err
    assert "internal error" not in r.stderr and "Traceback" not in r.stderr
    assert out.read_bytes() == old
    r = _cli(["match-pairs", "--features", feats, "--pairs", "exhaustive", "--out", out, "--device", "cpu"])
    assert r.returncode == 0 and len(_read_all(out)) == 6, r.stderr


def test_full_disk_during_to_colmap_names_the_database(tmp_path):
    pytest.importorskip("pycolmap")
    feats = _write_features(tmp_path / "features.h5", _scene(4, nodes=400))
    m = tmp_path / "matches.h5"
    match_pairs(feats, "exhaustive", m, device="cpu", progress=False)
    db = tmp_path / "d.db"
    r = _cli(["to-colmap", "--features", feats, "--matches", m, "--database", db, "--min-matches", "1",
              "--no-verify"], limit_bytes=16 * 1024)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    assert "cannot write" in r.stderr and str(db) in r.stderr and "internal error" not in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["features.h5", "matches.h5"]


def test_storage_error_translation():
    import errno

    from lightgluestick.durable import StorageError, storage_error

    e = storage_error(OSError(errno.ENOSPC, "No space left on device"), "/x/out.h5")
    assert isinstance(e, StorageError) and isinstance(e, ValueError) and "'/x/out.h5'" in str(e)
    hdf5 = OSError("Can't synchronously write data (file write failed: time = now, filename = 'p.h5', "
                   "file descriptor = 5, errno = 28, error message = 'No space left on device')")
    assert "No space left on device" in str(storage_error(hdf5, "p.h5"))
    assert storage_error(OSError(errno.ENOENT, "missing"), "p") is None
    assert storage_error(RuntimeError("database or disk is full"), "d.db") is not None


# ---- item 11: stored thresholds and the ONNX cache ----------------------------------------------------

@pytest.mark.parametrize("key,value", [("filter_threshold", float("nan")), ("filter_threshold", 5.0),
                                       ("line_filter_threshold", -0.5), ("depth_confidence", 2.0)])
def test_checkpoint_thresholds_checked_on_load(tmp_path, capsys, key, value):
    from lightgluestick.matching import LightGlueStick
    from lightgluestick.weights import resolve

    record = torch.load(resolve("aliked-lightglue-endpoints"), map_location="cpu", weights_only=True)
    record["config"][key] = value
    bad = tmp_path / "bad.pth"
    torch.save(record, bad)
    with pytest.raises(ValueError, match=rf"bad\.pth.*'{key}'"):
        LightGlueStick(weights=bad, input_dim=128)
    with pytest.raises(ValueError, match=rf"checkpoint dict given as weights.*'{key}'"):
        LightGlueStick(weights=record, input_dim=128)


def test_onnx_cache_slot_is_checked_before_use(tmp_path, monkeypatch):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from lightgluestick.matching.lightgluestick import LightGlueStick
    from lightgluestick.matching.onnx import cached_export, export_onnx, read_metadata

    monkeypatch.setenv("LIGHTGLUESTICK_CACHE", str(tmp_path / "cache"))
    torch.manual_seed(0)
    m = LightGlueStick(input_dim=128, descriptor_dim=64, n_layers=3, num_heads=2).eval()
    slot = cached_export(m, "aliked")
    assert read_metadata(slot)["n_layers"] == "3"
    export_onnx(m, tmp_path / "two.onnx", layers=2)  # another configuration copied into the slot
    shutil.copyfile(tmp_path / "two.onnx", slot)
    with pytest.warns(UserWarning, match="is not this matcher's export"):
        assert cached_export(m, "aliked") == slot
    assert read_metadata(slot)["n_layers"] == "3"
    slot.write_bytes(slot.read_bytes()[:500])  # a truncated file: a clear warning, exported again
    with pytest.warns(UserWarning, match="cannot be used"):
        cached_export(m, "aliked")
    assert read_metadata(slot)["n_layers"] == "3"
    assert cached_export(m, "aliked") == slot  # a good slot is used as it is


# ---- item 12: no silent no-ops ------------------------------------------------------------------------

@pytest.mark.parametrize("text", ["", "# only a comment\n\n   \n"])
def test_empty_pairs_file_is_an_error(tmp_path, capsys, text):
    feats = _write_features(tmp_path / "features.h5", _scene(2))
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(text)
    code, _, err = _run(["match-pairs", "--features", feats, "--pairs", pairs, "--out", tmp_path / "m.h5",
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
    code, _, err = _run(["extract", "--images", images, "--out", tmp_path / "f.h5", "--device", "cpu",
                         "--resize", "320", "--max-keypoints", "64", "--max-lines", "20", "--num-workers", "0"],
                        capsys)
    assert code == 0, err
    assert "'folder.jpg' (a folder, not an image file)" in err and "'loop.jpg' (a symbolic link that loops)" in err
    assert list(_read_all(tmp_path / "f.h5")) == ["a.jpg"]


ROW_WRITER = """
import sys
from pathlib import Path
import numpy as np
from lightgluestick.durable import StorageError
from lightgluestick_lab.train.rows import write_row
folder = Path(sys.argv[1])
try:
    write_row(folder, 3, {"keypoints0": np.zeros((4096, 2), np.float32)}, "{}")
except StorageError as exc:
    print("refused:", exc)
"""


def test_training_row_on_a_full_disk_is_a_storage_error_and_leaves_no_file(tmp_path):
    """The training cache's rows use the same durable writer: EFBIG (the file-size limit) is named."""
    script = tmp_path / "write_row.py"
    script.write_text(ROW_WRITER)
    folder = tmp_path / "rows"
    folder.mkdir()

    def full_disk():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    r = subprocess.run([sys.executable, str(script), str(folder)], env=_env(), capture_output=True, text=True,
                       timeout=120, preexec_fn=full_disk)
    assert r.returncode == 0, r.stderr
    assert "refused: cannot write" in r.stdout and "row_0000003.npz" in r.stdout and "File too large" in r.stdout
    assert list(folder.iterdir()) == []
