"""``lightgluestick train export`` after a crash: kill -9 of a real export, damaged leftovers,
caches with rows marked done but never written. Every rerun must give exactly (bitwise) the cache of an
uninterrupted export, or name the file to remove."""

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

import cv2
import h5py
import numpy as np
import pytest
import torch

from lightgluestick.cli import main
from lightgluestick_lab.train import CachedPairs, CacheWarning, export_split, invalid_rows, make_pipeline
from lightgluestick_lab.train.config import load_config
from lightgluestick_lab.train.rows import rows_dir

N_PAIRS = 8
TINY = dict(patch_shape=[160, 120], max_keypoints=64, max_lines=16, device="cpu", progress=False, num_threads=1)


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _image(seed: int, w: int = 320, h: int = 240) -> np.ndarray:
    """Smooth noise with filled and outlined rectangles (corners and edges for ALIKED and LSD)."""
    rng = np.random.default_rng(seed)
    img = cv2.resize((rng.uniform(0.3, 0.7, (h // 8, w // 8, 3)) * 255).astype(np.uint8), (w, h),
                     interpolation=cv2.INTER_CUBIC)
    for _ in range(12):
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        x1, y1 = x0 + int(rng.integers(20, 120)), y0 + int(rng.integers(20, 90))
        cv2.rectangle(img, (x0, y0), (x1, y1), tuple(int(v) for v in rng.integers(0, 255, 3)),
                      -1 if rng.uniform() < 0.5 else 2)
    return img


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """Images, a recipe, a pipeline and the reference: an uninterrupted export of ``N_PAIRS`` pairs."""
    root = tmp_path_factory.mktemp("recovery")
    imgs = root / "imgs"
    imgs.mkdir()
    for i in range(3):
        cv2.imwrite(str(imgs / f"{i}.png"), _image(100 + i))
    recipe = root / "tiny.yaml"
    recipe.write_text("".join(f"{k}: {v}\n" for k, v in dict(
        train_images=imgs, n_train_pairs=N_PAIRS, train_cache=root / "unused.h5",
        **{k: str(v).lower() if isinstance(v, bool) else v for k, v in TINY.items()}).items()))
    cfg = load_config(str(recipe), [])
    pipeline = make_pipeline(cfg, "cpu")
    ref = export_split(cfg, "train", out=str(root / "ref.h5"), pipeline=pipeline, progress=False)
    return {"root": root, "recipe": recipe, "cfg": cfg, "pipeline": pipeline, "ref": ref}


def _assert_same_cache(path: Path, ref: Path) -> None:
    """Every dataset (row by row) and the settings are bitwise those of ``ref``."""
    with h5py.File(path, "r") as a, h5py.File(ref, "r") as b:
        assert sorted(a) == sorted(b)
        assert a.attrs["config"] == b.attrs["config"] and a.attrs["format"] == b.attrs["format"]
        for name in b:
            x, y = a[name][:], b[name][:]
            assert x.dtype == y.dtype and x.shape == y.shape, name
            for k in range(len(y)):
                assert np.array_equal(x[k], y[k]), (name, k)
        assert a["done"][:].all()


def _export(setup, out: Path, **kw) -> Path:
    return export_split(setup["cfg"], "train", out=str(out), pipeline=setup["pipeline"], progress=False, **kw)


class _Counting:
    """A pipeline that counts its extractions."""

    def __init__(self, pipeline):
        self.pipeline, self.calls = pipeline, 0

    def extract(self, image):
        self.calls += 1
        return self.pipeline.extract(image)


# ------------------------------------------------------------------------------------------- row checks
def test_invalid_rows_flags_any_dataset_of_zeros(setup):
    """A row of the reference is valid; the same row with any one dataset never written (zeros) is not."""
    with h5py.File(setup["ref"], "r") as f:
        block = {n: f[n][:] for n in f if n != "done"}
    assert invalid_rows(block) == {}
    for name in block:
        if name == "source":  # 0 is a valid image index
            continue
        broken = {n: a.copy() for n, a in block.items()}
        broken[name][3] = 0
        bad = invalid_rows(broken)
        assert list(bad) == [3], name
    broken = {n: a.copy() for n, a in block.items()}
    broken["H_0to1"][1, 0, 0] = np.nan
    broken["image_size1"][5] = [160, 0]
    assert invalid_rows(broken) == {1: "H_0to1 is not a finite invertible 3x3 matrix",
                                    5: "image_size1 is not finite and positive"}


def test_cached_pairs_and_fit_name_the_file_and_row_of_invalid_data(setup, tmp_path, capsys):
    bad = tmp_path / "bad.h5"
    shutil.copy(setup["ref"], bad)
    with h5py.File(bad, "a") as f:
        f["image_size0"][3] = 0  # what a killed export of older versions left in rows marked done
    with pytest.raises(ValueError, match=r"bad\.h5.*row 3 \(image_size0 is not finite and positive\)"):
        CachedPairs(bad)
    # the loader checks every row it reads, including the big datasets not checked when opening
    shutil.copy(setup["ref"], bad)
    with h5py.File(bad, "a") as f:
        f["descriptors1"][6] = 0
    ds = CachedPairs(bad)
    ds[5]
    with pytest.raises(ValueError, match=r"bad\.h5.*row 6 \(descriptors1 are zero on every real slot\)"):
        ds[6]
    with pytest.raises(ValueError, match=r"row 6 \(descriptors1"):
        CachedPairs(bad, in_memory=True)
    del ds  # closes the file
    # fit: one line naming the file and the row
    with h5py.File(bad, "a") as f:
        f["H_0to1"][2] = 0
    assert main(["train", "fit", "--recipe", "cpu", f"train_cache={bad}", f"val_cache={bad}", "init=none", "n_layers=2",
                       "device=cpu", "num_threads=1", f"output_dir={tmp_path / 'run'}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "row 2 (H_0to1" in err[0]


# ------------------------------------------------------------------------------ rows marked done, never written
def test_rows_marked_done_but_never_written_are_exported_again(setup, tmp_path):
    """A cache whose rows are marked ``done`` but hold zeros (a killed export that never wrote them): the
    rerun redoes exactly those rows instead of reporting the cache complete."""
    out = tmp_path / "legacy.h5"
    shutil.copy(setup["ref"], out)
    with h5py.File(out, "a") as f:
        for name in f:
            if name not in ("done", "source"):
                f[name][2] = 0
                f[name][5] = 0
    counting = _Counting(setup["pipeline"])
    with pytest.warns(CacheWarning, match=r"legacy\.h5': invalid data in rows 2, 5 \("):
        export_split(setup["cfg"], "train", out=str(out), pipeline=counting, progress=False)
    assert counting.calls == 2 * 2
    _assert_same_cache(out, setup["ref"])
    assert not rows_dir(out).exists()


def test_kill9_during_export_then_rerun_equals_uninterrupted(setup, tmp_path):
    """kill -9 of a real ``lightgluestick train export`` once some pairs are done: the cache file is never
    half written, the finished pairs are kept, and the rerun gives the uninterrupted cache bitwise."""
    out = tmp_path / "train.h5"
    cmd = [sys.executable, "-m", "lightgluestick", "train", "export", "--recipe", str(setup["recipe"]),
           "--split", "train", "--out", str(out), "--no-progress"]
    rows = _kill_when_rows_done(cmd, out, 2)
    assert not out.exists()  # only written once complete
    counting = _Counting(setup["pipeline"])
    export_split(setup["cfg"], "train", out=str(out), pipeline=counting, progress=False)
    assert counting.calls == 2 * (N_PAIRS - rows)  # the pairs finished before the kill were kept
    _assert_same_cache(out, setup["ref"])
    assert not rows_dir(out).exists()


def _kill_when_rows_done(cmd, out: Path, n: int, timeout: float = 120.0) -> int:
    """Start ``cmd`` in its own process group, SIGKILL the group once ``n`` row files of ``out`` exist, and
    return how many there were. Fails when the export ends first (nothing would be interrupted)."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    p = subprocess.Popen(cmd, start_new_session=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    folder, t0 = rows_dir(out), time.monotonic()
    try:
        while len(list(folder.glob("row_*.npz"))) < n:
            assert p.poll() is None, f"the export ended before {n} pairs were stored: {p.stderr.read()[-2000:]!r}"
            assert time.monotonic() - t0 < timeout, "no progress"
            time.sleep(0.02)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        p.stderr.close()
    assert p.returncode == -signal.SIGKILL
    return len(list(folder.glob("row_*.npz")))


# ------------------------------------------------------------------------------------------------------------
def test_unreadable_part_file_is_discarded_not_taken_for_other_settings(setup, tmp_path):
    """``<out>.part<k>.h5`` of a sharded export of an older version: a part whose writer was killed cannot be
    opened by HDF5 and is discarded with a warning (its pairs are done again); a readable part gives its
    valid finished rows."""
    out = tmp_path / "sharded.h5"
    good, torn = Path(f"{out}.part0.h5"), Path(f"{out}.part1.h5")
    shutil.copy(setup["ref"], good)
    with h5py.File(good, "a") as f:  # shard 0 of 2 killed after two pairs
        done = np.zeros(N_PAIRS, bool)
        done[[0, 2]] = True
        f["done"][:] = done
    torn.write_bytes(Path(setup["ref"]).read_bytes()[:4096])  # an HDF5 file cut short
    with pytest.raises(OSError):
        h5py.File(torn, "r")
    counting = _Counting(setup["pipeline"])
    with pytest.warns(CacheWarning, match=r"sharded\.h5\.part1\.h5' cannot be read"):
        export_split(setup["cfg"], "train", out=str(out), pipeline=counting, progress=False)
    assert counting.calls == 2 * (N_PAIRS - 2)  # the rows of part0 were kept
    _assert_same_cache(out, setup["ref"])
    assert not good.exists() and not torn.exists() and not rows_dir(out).exists()


def test_part_file_with_other_settings_is_refused_naming_it(setup, tmp_path):
    out = tmp_path / "c.h5"
    part = Path(f"{out}.part1.h5")
    shutil.copy(setup["ref"], part)
    with h5py.File(part, "a") as f:
        config = json.loads(f.attrs["config"])
        f.attrs["config"] = json.dumps({**config, "seed": config["seed"] + 1}, sort_keys=True)
    with pytest.raises(ValueError, match=f"'{part}' was made with other settings.*remove that file"):
        _export(setup, out)
    assert part.exists() and not out.exists()
    _export(setup, out, overwrite=True)
    assert not part.exists()
    _assert_same_cache(out, setup["ref"])


def test_damaged_leftovers_are_redone_and_other_settings_refused(setup, tmp_path):
    """Row files are written under a temporary name and renamed, so a killed writer leaves only temporary
    files (removed); a row file damaged anyway is warned about and redone; an unreadable cache file and a
    row folder of other settings are errors naming them."""
    out = tmp_path / "c.h5"
    folder = rows_dir(out)
    folder.mkdir()
    (folder / ".row_0000002.npz.tmp4242").write_bytes(b"half a row")
    (folder / ".merge.h5.tmp4242").write_bytes(b"half a cache")
    (folder / "row_0000001.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.warns(CacheWarning, match=r"removed 1 damaged row file.*row_0000001\.npz"):
        _export(setup, out)
    _assert_same_cache(out, setup["ref"])
    assert not folder.exists()

    torn = tmp_path / "torn.h5"
    torn.write_bytes(Path(setup["ref"]).read_bytes()[:4096])
    with pytest.raises(ValueError, match=f"'{torn}' cannot be read"):
        _export(setup, torn)
    assert main(["train", "export", "--recipe", str(setup["recipe"]), "--split", "train", "--out", str(torn),
                        "--no-progress"]) == 2
    assert torn.exists()

    from lightgluestick_lab.train.rows import write_row

    with h5py.File(setup["ref"], "r") as f:
        row = {n: f[n][0] for n in f if n != "done"}
        config = json.loads(f.attrs["config"])
    folder = rows_dir(tmp_path / "o.h5")
    folder.mkdir()
    write_row(folder, 0, row, json.dumps({**config, "seed": config["seed"] + 1}, sort_keys=True))
    with pytest.raises(ValueError, match=f"'{folder}' holds rows of an export with other settings"):
        _export(setup, tmp_path / "o.h5")


@pytest.mark.slow
def test_kill9_during_sharded_export_then_rerun_equals_uninterrupted(setup, tmp_path):
    """kill -9 of ``export --workers 2`` and its workers once some pairs are done, then the same command
    again: the uninterrupted cache, bitwise."""
    out = tmp_path / "sharded.h5"
    cmd = [sys.executable, "-m", "lightgluestick", "train", "export", "--recipe", str(setup["recipe"]),
           "--split", "train", "--out", str(out), "--no-progress", "--workers", "2"]
    _kill_when_rows_done(cmd, out, 2)
    assert not out.exists() and not list(tmp_path.glob("sharded.h5.part*"))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"train: {N_PAIRS} pairs" in r.stdout
    _assert_same_cache(out, setup["ref"])
    assert not rows_dir(out).exists()


# ==== a training row on a full disk: the durable writer's StorageError, no file left ===========================

REPO = Path(__file__).resolve().parents[3]


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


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


# ==== end of the full-disk training-row test ==================================================================
