"""Feature-cache rows left invalid by an interrupted export (issue #15): detected, named with the file and row."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch

from lightgluestick.train.cache import CachedPairs, export_split, invalid_rows
from lightgluestick.train.config import load_config
from lightgluestick.train.loop import main_train, make_pipeline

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
    assert main_train(["--recipe", "cpu", f"train_cache={bad}", f"val_cache={bad}", "init=none", "n_layers=2",
                       "device=cpu", "num_threads=1", f"output_dir={tmp_path / 'run'}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "row 2 (H_0to1" in err[0]
