"""The training entry points of the matcher (:class:`~lightgluestick_lab.train.model.TrainableLightGlueStick`):
every layer's outputs, the start at layer ``k`` from cached node states, the node states after ``n`` layers."""

from __future__ import annotations

import copy

import pytest
import torch

from lightgluestick.matching import LightGlueStick, pad_batch
from lightgluestick_lab.bench.matcher import synthetic_wireframe_pair
from lightgluestick_lab.train.model import TrainableLightGlueStick


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def parity_dir(fixtures_dir):
    d = fixtures_dir / "lightgluestick_parity"
    if not (d / "weights.pt").is_file():
        pytest.skip(f"parity fixtures not found in {d}")
    return d


@pytest.fixture(scope="module")
def model64(parity_dir):
    """The 9-layer model with the fixture weights, in float64."""
    ckpt = torch.load(parity_dir / "weights.pt", map_location="cpu", weights_only=True)
    sd = {k[8:]: v.float() for k, v in ckpt["model"].items() if k.startswith("matcher.")}
    model = TrainableLightGlueStick()
    model.load_state_dict(sd, strict=True)
    return model.eval().double()


def _case_input(parity_dir, name):
    case = torch.load(parity_dir / f"case_{name}.pt", map_location="cpu", weights_only=False)

    def cast(x):
        if isinstance(x, dict):
            return {k: cast(v) for k, v in x.items()}
        return x.to(torch.float64) if torch.is_tensor(x) and x.is_floating_point() else x

    return cast(case["input"])


def _small(n_layers=3, **conf):
    torch.manual_seed(0)
    return TrainableLightGlueStick(input_dim=128, descriptor_dim=32, n_layers=n_layers, num_heads=2, **conf)


def test_return_all_layers(model64, parity_dir):
    data = _case_input(parity_dir, "small")
    m = copy.copy(model64)
    m.conf = copy.copy(model64.conf)
    m.conf.depth_confidence = 0.03
    with torch.no_grad():
        early = m(data)
        full = m(data, return_all_layers=True)  # disables early exit
    n = m.conf.n_layers
    assert full["early_exit_layer_idx"] == n and early["early_exit_layer_idx"] == 6
    for key in ("all_log_assignment", "all_line_log_assignment", "all_confidence_logits0", "all_confidence_logits1"):
        assert len(full[key]) == n
    assert torch.equal(full["all_log_assignment"][-1], full["log_assignment"])
    # head 5 on layer 5's descriptors is what the early exit returns
    assert (full["all_log_assignment"][5] - early["log_assignment"]).abs().max() < 1e-9
    assert (full["all_line_log_assignment"][5] - early["line_log_assignment"]).abs().max() < 1e-9
    N0, N1 = data["keypoints0"].shape[1], data["keypoints1"].shape[1]
    assert full["all_confidence_logits0"][0].shape == (1, N0)
    assert full["all_confidence_logits1"][8].shape == (1, N1)


def test_confidence_logits_are_detached():
    data = synthetic_wireframe_pair(30, 6, seed=5)
    model = _small().train()
    out = model(data, return_all_layers=True)
    out["all_confidence_logits0"][2].sum().backward()
    assert model.token_confidence[2].token[0].weight.grad is not None
    assert all(p.grad is None for p in model.transformers.parameters())


def test_plain_forward_is_the_products():
    data = synthetic_wireframe_pair(60, 15, seed=2)
    lab = _small(depth_confidence=0.5, width_confidence=0.9).eval()
    product = LightGlueStick(input_dim=128, descriptor_dim=32, n_layers=3, num_heads=2, depth_confidence=0.5,
                             width_confidence=0.9).eval()
    product.load_state_dict(lab.state_dict())
    with torch.no_grad():
        a, b = lab(data), product(data)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]) if torch.is_tensor(a[k]) else a[k] == b[k], k


@pytest.mark.parametrize("batched", [False, True])
def test_start_from_trunk_states_equals_the_full_forward(batched):
    data = synthetic_wireframe_pair(60, 15, seed=2)
    if batched:
        data = pad_batch([data, synthetic_wireframe_pair(40, 9, seed=4)])
    model = _small(n_layers=4).double().eval()
    with torch.no_grad():
        full = model(data, return_all_layers=True)
        states = model.trunk_states(data, [0, 2, 3])
        assert set(states) == {0, 2, 3}
        assert torch.equal(model.trunk_states(data, 2)[0], states[2][0])
        for k in (1, 2, 3):
            st = model.trunk_states(data, k)
            part = model(data, return_all_layers=True, start_layer=k, states=st)
            assert len(part["all_log_assignment"]) == 4 - k
            for key in ("log_assignment", "line_log_assignment", "matches0", "line_matches1", "prune0"):
                assert torch.allclose(part[key], full[key], rtol=0, atol=1e-12), (k, key)
            for j in range(4 - k):
                assert torch.allclose(part["all_log_assignment"][j], full["all_log_assignment"][k + j], atol=1e-12)
        train = model.train()(data, start_layer=2, states=states[2])
        assert "all_log_assignment" not in train
        assert torch.allclose(train["log_assignment"], full["log_assignment"], atol=1e-12)


def test_state_checks():
    data = synthetic_wireframe_pair(30, 6, seed=5)
    model = _small().eval()
    states = model.trunk_states(data, 1)
    with pytest.raises(ValueError, match="start_layer"):
        model(data, start_layer=3, states=states)
    with pytest.raises(ValueError, match="states"):
        model(data, start_layer=1)
    with pytest.raises(ValueError, match="must be"):
        model(data, return_all_layers=True, start_layer=1, states=(states[0][:, :-1], states[1]))
    with pytest.raises(TypeError):
        model(data, return_all_layers=True, start_layer=1, states=states[0])
    with pytest.raises(ValueError, match="n must"):
        model.trunk_states(data, 3)
    pruned = _small(width_confidence=0.9).eval()
    with pytest.raises(ValueError, match="early exit and pruning off"):
        pruned(data, start_layer=1, states=states)


def test_no_nodes():
    data = synthetic_wireframe_pair(30, 6, seed=5)
    for i in (0, 1):
        data[f"keypoints{i}"] = data[f"keypoints{i}"][:, :0]
        data[f"descriptors{i}"] = data[f"descriptors{i}"][:, :0]
        data[f"lines_junc_idx{i}"] = data[f"lines_junc_idx{i}"][:, :0]
        data[f"lines{i}"] = data[f"lines{i}"][:, :0]
        data.pop(f"keypoint_scores{i}", None)
        data.pop(f"line_scores{i}", None)
    model = _small().eval()
    out = model(data, return_all_layers=True)
    assert out["log_assignment"].shape == (1, 0, 0)
    s0, s1 = model.trunk_states(data, 1)
    assert s0.shape == (1, 0, 32) and s1.shape == (1, 0, 32)


def test_inputs_not_modified():
    data = pad_batch([synthetic_wireframe_pair(30, 6, seed=5), synthetic_wireframe_pair(20, 4, seed=6)])
    data.pop("view0")
    before = {k: (v.clone() if torch.is_tensor(v) else copy.deepcopy(v)) for k, v in data.items()}
    model = _small(width_confidence=0.9).train()
    out = model(data, return_all_layers=True)
    model.trunk_states(data, [0, 1])
    assert len(out["all_log_assignment"]) == 3
    for k, v in before.items():
        assert torch.equal(v, data[k]) if torch.is_tensor(v) else v.keys() == data[k].keys(), k
