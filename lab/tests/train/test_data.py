"""Homography pairs, the kornia "lg" augmentation and the config / lr rule."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from lightgluestick.cli import main
from lightgluestick_lab.train import ExpLR
from lightgluestick_lab.train.augment import LGAugmentation
from lightgluestick_lab.train.config import TrainConfig, load_config
from lightgluestick_lab.train.data import HomographyPairs, image_list


def _folder(tmp_path, n=3, w=200, h=150):
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(n):
        rng = np.random.default_rng(i)
        img = cv2.resize((rng.uniform(0, 255, (h // 10, w // 10, 3))).astype(np.uint8), (w, h),
                         interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(d / f"{i}.png"), img)
    (d / "notes.txt").write_text("not an image")
    return d


def test_image_list_sources(tmp_path):
    d = _folder(tmp_path)
    assert [p.name for p in image_list(d)] == ["0.png", "1.png", "2.png"]
    lst = tmp_path / "split.txt"
    lst.write_text("imgs/2.png\n\n# comment\nimgs/0.png\n")
    assert [p.name for p in image_list(lst)] == ["2.png", "0.png"]
    with pytest.raises(ValueError, match="not found"):
        image_list(tmp_path / "nope")
    lst.write_text("imgs/9.png\n")
    with pytest.raises(ValueError, match="not found"):
        image_list(lst)


def test_line_images_split_is_scene_disjoint(data_dir):
    train = image_list(data_dir / "line_images" / "train.txt")
    val = image_list(data_dir / "line_images" / "val.txt")
    assert len(train) > 500 and len(val) > 50
    assert not set(p.name for p in train) & set(p.name for p in val)


def test_pairs_deterministic_and_consistent(tmp_path):
    d = _folder(tmp_path)
    ds = HomographyPairs(d, n_pairs=5, seed=3, patch_shape=(96, 64), augment=False)
    assert len(ds) == 5
    a, b = ds[4], HomographyPairs(d, n_pairs=5, seed=3, patch_shape=(96, 64), augment=False)[4]
    for k in a:
        assert torch.equal(a[k], b[k]), k
    c = HomographyPairs(d, n_pairs=5, seed=4, patch_shape=(96, 64), augment=False)[4]
    assert not torch.equal(a["H_0to1"], c["H_0to1"])
    assert a["image0"].shape == (3, 64, 96) and a["image0"].dtype == torch.float32
    assert a["image_size0"].tolist() == [96.0, 64.0]
    # every image is used once per pass over the folder
    assert sorted(int(ds[i]["source"]) for i in range(3)) == [0, 1, 2]
    # H_0to1 maps view 0 onto view 1: check on the source image through the two sampled warps
    img0, img1 = a["image0"].permute(1, 2, 0).numpy(), a["image1"].permute(1, 2, 0).numpy()
    warped = cv2.warpPerspective(img0, a["H_0to1"].double().numpy(), (96, 64))
    ones = cv2.warpPerspective(np.ones((64, 96), np.float32), a["H_0to1"].double().numpy(), (96, 64),
                               flags=cv2.INTER_NEAREST)
    mask = cv2.erode((ones > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    mask &= cv2.erode((img1.sum(-1) > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    if mask.mean() > 0.1:
        assert np.abs(warped - img1)[mask].mean() < 0.05


def test_pairs_resample_each_epoch(tmp_path):
    d = _folder(tmp_path)
    ds = HomographyPairs(d, n_pairs=2, seed=0, patch_shape=(64, 48), augment=False, resample_each_epoch=True)
    h0 = ds[0]["H_0to1"]
    ds.set_epoch(1)
    assert not torch.equal(h0, ds[0]["H_0to1"])
    ds.set_epoch(0)
    assert torch.equal(h0, ds[0]["H_0to1"])


def test_pairs_bad_arguments(tmp_path):
    d = _folder(tmp_path)
    with pytest.raises(ValueError):
        HomographyPairs(d, n_pairs=0)
    with pytest.raises(ValueError, match="unknown homography"):
        HomographyPairs(d, homography={"dificulty": 0.3})
    with pytest.raises(IndexError):
        HomographyPairs(d, n_pairs=2, augment=False)[2]


def test_augmentation_deterministic_and_p():
    x = torch.rand(3, 48, 64)
    x0 = x.clone()
    aug = LGAugmentation(p=1.0)
    outs = [aug(x, np.random.default_rng(s)) for s in range(12)]
    assert torch.equal(x, x0)  # input untouched
    assert torch.equal(outs[3], aug(x, np.random.default_rng(3)))
    for o in outs:
        assert o.shape == x.shape and o.dtype == x.dtype and o.min() >= 0 and o.max() <= 1
    # at p = 1 each view runs the chain; brightness/contrast alone fires with p = 0.5, so most differ
    assert sum(not torch.allclose(o, x) for o in outs) >= 6
    # brightness/contrast only darken (limits (-0.4, 0) and (-0.3, 0)), gamma < 1 brightens
    none = LGAugmentation(p=0.0)
    assert all(torch.equal(none(x, np.random.default_rng(s)), x) for s in range(5))
    with pytest.raises(ValueError):
        aug(torch.rand(48, 64), np.random.default_rng(0))


def test_augmentation_hsv_value_shift_darkens():
    aug = LGAugmentation()
    x = torch.full((1, 3, 16, 16), 0.8)
    y = aug._hsv(x, np.random.default_rng(0))
    # grey has no hue or saturation: only V moves, by -100/255 .. -40/255
    assert torch.allclose(y[:, 0], y[:, 1], atol=1e-5) and torch.allclose(y[:, 1], y[:, 2], atol=1e-5)
    shift = float(0.8 - y.mean())
    assert 40 / 255 - 1e-4 <= shift <= 100 / 255 + 1e-4


def test_config_recipes_and_errors(tmp_path):
    for name in ("cpu", "gpu"):
        cfg = load_config(name)
        assert isinstance(cfg, TrainConfig) and cfg.lr == 1e-4
    with pytest.raises(ValueError, match="unknown config keys"):
        load_config("cpu", ["lrr=3"])
    with pytest.raises(ValueError, match="unknown recipe"):
        load_config("tpu")
    with pytest.raises(ValueError, match="batch_size"):
        load_config("cpu", ["batch_size=0"])
    cfg = load_config("cpu", {"batch_size": 2, "clip_grad": 1.0})
    assert cfg.batch_size == 2 and cfg.clip_grad == 1.0
    y = tmp_path / "r.yaml"
    y.write_text("train_cache: x.h5\nepochs: 3\n")
    assert load_config(y).epochs == 3


def test_lr_rule_matches_reference_schedule():
    # reference: 40 epochs, decay from epoch 20, /10 every 10 epochs: epoch 20 at 7.94e-5, epoch 39 at 1e-6
    cfg = TrainConfig(train_cache="x.h5", epochs=40)
    p = cfg.lr_params(steps_per_epoch=100, total_steps=4000)
    assert p["start"] == 20 and p["exp_div_10"] == 10
    rule = ExpLR(**p)
    assert rule(19 * 100 + 99) == 1.0
    assert rule(20 * 100) == pytest.approx(10 ** -0.1)
    assert 1e-4 * rule(39 * 100) == pytest.approx(1e-6)
    # a 6-epoch recipe: decay from epoch 3, down 100x at the last epoch
    p = TrainConfig(train_cache="x.h5", epochs=6).lr_params(10, 60)
    rule = ExpLR(**p)
    assert rule(29) == 1.0 and rule(59) == pytest.approx(0.01)
    # a single epoch never decays
    assert ExpLR(**TrainConfig(train_cache="x.h5", epochs=1).lr_params(10, 10))(9) == 1.0
    assert ExpLR(1, 1, 1, enabled=False)(1000) == 1.0


# ==== `train` overrides that are no YAML, a device the machine lacks ===========================================

def _run(args, capsys):
    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    return code, err


def test_train_overrides_bad_yaml_and_device_exit_2(capsys):
    code, err = _run(["train", "fit", "--recipe", "cpu", "lr=[1, 2"], capsys)
    assert code == 2 and "not valid YAML" in err and "internal error" not in err
    if not torch.cuda.is_available():
        from lightgluestick_lab.train.config import load_config
        from lightgluestick_lab.train.loop import Trainer

        with pytest.raises(ValueError, match=r"device=cuda: .*CUDA is not available"):
            Trainer(load_config("cpu", ["device=cuda"]), train_set=[], val_set=[], model=torch.nn.Linear(1, 1))


# ==== end of the override and device tests ====================================================================
