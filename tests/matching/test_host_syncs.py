"""No host synchronisation inside the matcher's layer loop except the early-exit decision (what a GPU waits for).

A ``TorchFunctionMode`` records every call that makes the host wait for the device (``bool(tensor)``,
``.item()``, ``int(tensor)``, ``.tolist()``, ``.cpu()``, ``nonzero``) between the start of the first
transformer layer and the end of the last one.
"""

from __future__ import annotations

import pytest
import torch
from torch.overrides import TorchFunctionMode

from lightgluestick.matching import LightGlueStick
from lightgluestick_lab.bench.matcher import synthetic_wireframe_pair

SYNCS = {"__bool__", "item", "tolist", "cpu", "nonzero", "__int__", "__float__", "__index__", "numpy", "argwhere"}


class _SyncRecorder(TorchFunctionMode):
    def __init__(self) -> None:
        super().__init__()
        self.active = False
        self.calls = []

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", str(func))
        if self.active and name in SYNCS:
            self.calls.append(name)
        return func(*args, **(kwargs or {}))


def _loop_syncs(model: LightGlueStick, data) -> list:
    rec = _SyncRecorder()
    first, last = model.transformers[0], model.transformers[-1]
    h0 = first.register_forward_pre_hook(lambda *a: setattr(rec, "active", True))
    h1 = last.register_forward_hook(lambda *a: setattr(rec, "active", False))
    try:
        with rec, torch.inference_mode():
            model(data)
    finally:
        h0.remove()
        h1.remove()
    return rec.calls


@pytest.mark.parametrize("almp", ["sparse", "dense"])
def test_layer_loop_has_no_host_sync(almp, one_thread):
    torch.manual_seed(0)
    model = LightGlueStick(input_dim=128, n_layers=3, almp=almp, almp_dense_below=0).eval()
    calls = _loop_syncs(model, synthetic_wireframe_pair(60, 15, seed=2))
    assert calls == []


def test_early_exit_decision_is_the_one_sync_per_layer(one_thread):
    torch.manual_seed(0)  # random weights: confidences near 0.5, so no pair exits early
    model = LightGlueStick(input_dim=128, n_layers=4, depth_confidence=0.95).eval()
    data = synthetic_wireframe_pair(60, 15, seed=2)
    calls = _loop_syncs(model, data)
    with torch.inference_mode():
        assert model(data)["early_exit_layer_idx"] == 4
    # one decision after each of the first 3 layers (the 4th layer's comes after the window)
    assert calls == ["__int__"] * 3


def test_recorder_sees_a_sync(one_thread):
    """The recorder is not blind: a bool() of a tensor inside a layer is caught."""
    torch.manual_seed(0)
    model = LightGlueStick(input_dim=128, n_layers=2).eval()
    def hook(mod, inp, out):
        bool(out[0].sum() > 0)  # a host sync (the hook returns None: the output is unchanged)

    h = model.transformers[0].register_forward_hook(hook)
    try:
        calls = _loop_syncs(model, synthetic_wireframe_pair(30, 6, seed=1))
    finally:
        h.remove()
    assert calls == ["__bool__"]
