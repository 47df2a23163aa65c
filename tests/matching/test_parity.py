"""Parity of LightGlueStick with the official matcher (../shared/fixtures/lightgluestick_parity).

float64 first (the exact math, independent of kernels and op order: log-assignments within 1e-4 of
``output_fp64``, index outputs and the exit layer equal), then float32 against ``output``
(log-assignments within 2e-3, index outputs equal except near-threshold ties). See the fixture
README, "How to test parity". Both ALMP forms are checked.
"""

from __future__ import annotations

import pytest
import torch

from lightgluestick.matching import LightGlueStick

CASES = [
    "small",
    "medium",
    "realistic",
    "early_exit",
    "no_early_exit_same_input",
    "pruning",
    "pruning_early_exit",
    "junction_hub",
    "one_line",
    "one_line_vs_many",
    "empty0",
]
FLOAT_KEYS = ("log_assignment", "line_log_assignment", "raw_line_scores",
              "matching_scores0", "matching_scores1", "line_matching_scores0", "line_matching_scores1")
INDEX_KEYS = ("matches0", "matches1", "line_matches0", "line_matches1", "prune0", "prune1")


@pytest.fixture(autouse=True, scope="module")
def _one_thread(one_thread):
    """One intra-op thread for every test of this module (conftest.one_thread)."""


@pytest.fixture(scope="module")
def official_state_dict(parity_dir):
    ckpt = torch.load(parity_dir / "weights.pt", map_location="cpu", weights_only=True)
    return {k[8:]: v.float() for k, v in ckpt["model"].items() if k.startswith("matcher.")}


def _cast(x, dtype):
    if isinstance(x, dict):
        return {k: _cast(v, dtype) for k, v in x.items()}
    if torch.is_tensor(x) and x.is_floating_point():
        return x.to(dtype)
    return x


@pytest.fixture(scope="module")
def official_model(official_state_dict):
    model = LightGlueStick()
    model.load_state_dict(official_state_dict, strict=True)
    return model.eval()


_CASES = {}


def _case(parity_dir, name):
    if name not in _CASES:
        _CASES[name] = torch.load(parity_dir / f"case_{name}.pt", map_location="cpu", weights_only=False)
    return _CASES[name]


def _run(parity_dir, model, name, almp, dtype):
    case = _case(parity_dir, name)
    cfg = case["config"]
    # the configuration is read at forward time: one model serves every case
    model.conf.depth_confidence = float(cfg["depth_confidence"])
    model.conf.width_confidence = float(cfg["width_confidence"])
    model.conf.filter_threshold = float(cfg["filter_threshold"])
    model.conf.almp = almp
    model.conf.almp_dense_below = 0  # exercise the neighbour table itself on every case
    model = model.to(dtype)
    inputs = _cast(case["input"], dtype)
    before = {k: v.clone() for k, v in inputs.items() if torch.is_tensor(v)}
    with torch.no_grad():
        out = model(inputs)
    for k, v in before.items():  # the forward never writes into its inputs
        assert torch.equal(inputs[k], v), k
    return case, out


def _max_dev(a, b):
    if a.numel() == 0:
        return 0.0
    return (a.double() - b.double()).abs().max().item()


@pytest.mark.parametrize("almp", ["sparse", "dense"])
@pytest.mark.parametrize("name", CASES)
def test_parity_float64(parity_dir, official_model, name, almp):
    case, out = _run(parity_dir, official_model, name, almp, torch.float64)
    ref = case["output_fp64"]
    assert set(ref) <= set(out), set(ref) - set(out)
    for key, v in ref.items():
        o = out[key]
        if key == "early_exit_layer_idx":
            assert o == v
            continue
        assert o.shape == v.shape, (key, o.shape, v.shape)
        if key in INDEX_KEYS:
            assert torch.equal(o.to(v.dtype), v), key
            if key.startswith("prune"):
                assert o.dtype.is_floating_point == v.dtype.is_floating_point, key
        else:
            assert o.dtype == torch.float64, key
            assert _max_dev(o, v) < 1e-4, (key, _max_dev(o, v))
    if name == "empty0":  # the official early-return branch: exactly its keys
        assert set(out) == set(ref)


@pytest.mark.parametrize(
    "name,almp",
    [(c, "sparse") for c in CASES]
    # the dense form is compared in float64 on every case; in float32 on the small graphs only
    + [(c, "dense") for c in ("small", "junction_hub", "pruning", "one_line_vs_many", "early_exit")],
)
def test_parity_float32(parity_dir, official_model, name, almp):
    case, out = _run(parity_dir, official_model, name, almp, torch.float32)
    ref = case["output"]
    th = case["config"]["filter_threshold"]
    for key in ("log_assignment", "line_log_assignment", "raw_line_scores"):
        if key in ref:
            assert out[key].shape == ref[key].shape
            assert _max_dev(out[key], ref[key]) < 2e-3, (key, _max_dev(out[key], ref[key]))
    assert out.get("early_exit_layer_idx") == ref.get("early_exit_layer_idx")
    for key in INDEX_KEYS:
        if key not in ref:
            continue
        o, v = out[key], ref[key]
        differ = o.to(v.dtype) != v
        if key.startswith("prune") or not bool(differ.any()):
            assert not bool(differ.any()), key
            continue
        # a differing match is allowed only where the official score sits at the threshold
        score_key = key.replace("matches", "matching_scores")
        near = (ref[score_key] - th).abs() < 1e-3
        assert bool(near[differ].all()), key
