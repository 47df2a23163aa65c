"""Fixtures shared by the training tests: one torch thread, and the tiny exported caches."""

from __future__ import annotations

import cv2
import pytest
import torch
from _train_helpers import N_LAYERS, SMALL, _synthetic

from lightgluestick_lab.train import CachedPairs, build_model, export_split
from lightgluestick_lab.train.config import load_config
from lightgluestick_lab.train.trunk import export_trunk


@pytest.fixture(scope="module")
def _one_thread():
    """Tiny tensors: one thread is faster, and far faster on a loaded machine (no spinning workers).

    Not autouse: a module opts in with ``pytestmark = pytest.mark.usefixtures("_one_thread")``."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny exported cache: 4 train and 2 val pairs of synthetic images."""
    root = tmp_path_factory.mktemp("train")
    imgs = root / "imgs"
    imgs.mkdir()
    for i in range(4):
        cv2.imwrite(str(imgs / f"{i}.png"), cv2.cvtColor(_synthetic(i), cv2.COLOR_RGB2BGR))
    cfg = load_config(None, dict(train_images=str(imgs), val_images=str(imgs), train_cache=str(root / "train.h5"),
                                 val_cache=str(root / "val.h5"), n_train_pairs=4, n_val_pairs=2, **SMALL))
    export_split(cfg, "train", progress=False)
    export_split(cfg, "val", progress=False)
    return {"root": root, "imgs": imgs, "cfg": cfg}


def _init(tmp_path_factory) -> str:
    """A random 4-layer matcher whose ALMP updates are zero (as LightGlue on endpoints), saved as a file."""
    from lightgluestick.matching import LightGlueStick
    from lightgluestick.matching.checkpoints import save_checkpoint

    torch.manual_seed(0)
    model = LightGlueStick(weights=None, input_dim=128, n_layers=N_LAYERS)
    with torch.no_grad():
        for t in model.transformers:
            t.line_layer.ffn[-1].weight.zero_()
            t.line_layer.ffn[-1].bias.zero_()
    path = tmp_path_factory.mktemp("init") / "init.pth"
    save_checkpoint(model, path, half=False)
    return str(path)


@pytest.fixture(scope="module")
def trunk_tiny(tmp_path_factory):
    """The 4-layer trunk cache of 6 pairs (and its plain cache) of the trunk and sitting tests."""
    root = tmp_path_factory.mktemp("trunk")
    imgs = root / "imgs"
    imgs.mkdir()
    for i in range(4):
        cv2.imwrite(str(imgs / f"{i}.png"), cv2.cvtColor(_synthetic(i), cv2.COLOR_RGB2BGR))
    init = _init(tmp_path_factory)
    values = dict(train_images=str(imgs), train_cache=str(root / "train.h5"), n_train_pairs=6, init=init,
                  max_keypoints_range=[24, 64], trunk_cache=str(root / "trunk"), trunk_splits=[1, 2, N_LAYERS],
                  batch_size=2, epochs=1, **SMALL)
    cfg = load_config(None, values)
    export_split(cfg, "train", progress=False)
    base = CachedPairs(cfg.train_cache)
    export_trunk(base, build_model(cfg), cfg.trunk_cache, cfg.trunk_splits, cfg.max_keypoints_range, cfg.seed,
                 progress=False)
    return {"root": root, "values": values, "cfg": cfg, "base": base}
