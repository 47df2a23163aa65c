"""Bad matcher input -> a clear ValueError/TypeError naming the problem; valid edge cases pass;
inputs are never modified in place."""

from __future__ import annotations

import pytest
import torch

from lightgluestick.matching import LightGlueStick, pad_batch, validate_inputs

D = 32


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return LightGlueStick(input_dim=D, descriptor_dim=D, n_layers=2, num_heads=2).eval()


def _pair(n0=12, n1=10, l0=3, l1=2, B=1):
    g = torch.Generator().manual_seed(0)
    data = {}
    for i, (n, n_lines) in enumerate(((n0, l0), (n1, l1))):
        kp = torch.rand(B, n, 2, generator=g) * 100
        idx = torch.arange(2 * n_lines).view(1, n_lines, 2).repeat(B, 1, 1)
        data.update({
            f"keypoints{i}": kp,
            f"descriptors{i}": torch.randn(B, n, D, generator=g),
            f"keypoint_scores{i}": torch.rand(B, n, generator=g),
            f"lines{i}": torch.rand(B, n_lines, 2, 2, generator=g) * 100,
            f"lines_junc_idx{i}": idx,
            f"line_scores{i}": torch.rand(B, n_lines, generator=g),
            f"view{i}": {"image_size": torch.tensor([[100.0, 100.0]] * B)},
        })
    return data


def test_valid_input_passes(model):
    data = _pair()
    validate_inputs(data, D)
    out = model(data)
    assert out["matches0"].shape == (1, 12)


# ----------------------------------------------------------------------------------- bad input


def _expect(model, data, exc, match):
    with pytest.raises(exc, match=match):
        validate_inputs(data, D)
    with pytest.raises(exc, match=match):  # the model validates too
        model(data)


def test_missing_keys(model):
    for key in ("keypoints0", "descriptors1"):
        data = _pair()
        del data[key]
        _expect(model, data, ValueError, f"missing key '{key}'")


def test_not_a_dict_or_not_tensors(model):
    with pytest.raises(TypeError, match="dict"):
        validate_inputs([1, 2], D)
    data = _pair()
    data["keypoints0"] = data["keypoints0"].numpy()
    _expect(model, data, TypeError, "keypoints0.*torch.Tensor")


def test_wrong_descriptor_dim(model):
    data = _pair()
    data["descriptors0"] = torch.randn(1, 12, D + 1)
    _expect(model, data, ValueError, "give 33-d")


def test_descriptors_in_bdn_layout(model):
    data = _pair()
    data["descriptors1"] = data["descriptors1"].transpose(1, 2).contiguous()
    _expect(model, data, ValueError, r"\[B, D, N\] layout")


def test_descriptor_rows_mismatch(model):
    data = _pair()
    data["descriptors0"] = data["descriptors0"][:, :5]
    _expect(model, data, ValueError, "5 rows but 'keypoints0' has 12")


@pytest.mark.parametrize("key", ["keypoints0", "keypoints1", "descriptors0", "descriptors1"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_nan_inf(model, key, bad):
    data = _pair()
    data[key] = data[key].clone()
    data[key][0, 3, 1] = bad
    _expect(model, data, ValueError, f"'{key}' contains NaN or inf")


def test_keypoints_shape(model):
    data = _pair()
    data["keypoints0"] = data["keypoints0"][0]
    _expect(model, data, ValueError, r"'keypoints0' must have shape \[B, N, 2\]")
    data = _pair()
    data["keypoints1"] = torch.rand(1, 10, 3)
    _expect(model, data, ValueError, r"'keypoints1' must have shape \[B, N, 2\]")
    data = _pair()
    data["keypoints0"] = data["keypoints0"].long()
    _expect(model, data, TypeError, "floating point")


def test_lines_shape(model):
    data = _pair()
    data["lines0"] = torch.rand(1, 3, 4)
    _expect(model, data, ValueError, r"'lines0' must have shape \[B, L, 2, 2\]")
    data = _pair()
    data["lines1"] = torch.rand(1, 5, 2, 2)  # 5 lines but 2 junction pairs
    _expect(model, data, ValueError, "'lines_junc_idx1' has 2 lines but 'lines1' has 5")


@pytest.mark.parametrize("value", [-1, 12, 1000])
def test_junction_index_out_of_range(model, value):
    data = _pair()
    data["lines_junc_idx0"] = data["lines_junc_idx0"].clone()
    data["lines_junc_idx0"][0, 1, 0] = value
    _expect(model, data, ValueError, f"holds index {value}, out of range for 12 nodes")


def test_junction_index_shape_and_dtype(model):
    data = _pair()
    data["lines_junc_idx0"] = data["lines_junc_idx0"].reshape(1, 6)
    _expect(model, data, ValueError, r"'lines_junc_idx0' must have shape \[B, L, 2\]")
    data = _pair()
    data["lines_junc_idx1"] = data["lines_junc_idx1"].float()
    _expect(model, data, TypeError, "'lines_junc_idx1' must be an integer tensor")
    data = _pair()
    data["lines_junc_idx1"] = data["lines_junc_idx1"].int()  # int32 is fine (the official code takes it)
    validate_inputs(data, D)


def test_lines_without_junction_indices(model):
    data = _pair()
    del data["lines_junc_idx0"]
    _expect(model, data, ValueError, "'lines0' holds 3 lines but 'lines_junc_idx0' is missing")


def test_mismatched_batch_sizes(model):
    base = _pair(B=2)
    for key in ("keypoints1", "descriptors0", "lines_junc_idx1", "lines0"):
        data = dict(base)
        data[key] = data[key][:1]
        _expect(model, data, ValueError, "batch size mismatch")


def test_bad_masks_and_image_size(model):
    data = _pair()
    data["keypoint_mask0"] = torch.ones(1, 12)
    _expect(model, data, TypeError, "keypoint_mask0.*bool")
    data = _pair()
    data["line_mask1"] = torch.ones(1, 3, dtype=torch.bool)
    _expect(model, data, ValueError, "line_mask1")
    data = _pair()
    data["keypoint_mask0"] = torch.arange(12)[None] < 2  # junction 2..5 would be padding
    _expect(model, data, ValueError, "padded nodes")
    data = _pair()
    data["view0"] = {"image_size": torch.tensor([[100.0, 0.0]])}
    _expect(model, data, ValueError, "finite and positive")
    data = _pair()
    data["view1"] = {"image_size": torch.tensor([100.0, 100.0, 3.0])}
    _expect(model, data, ValueError, "image_size")


def test_pad_batch_errors():
    with pytest.raises(ValueError, match="at least one"):
        pad_batch([])
    a, b = _pair(), _pair(n0=5)
    del b["view0"]
    with pytest.raises(ValueError, match="image_size"):
        pad_batch([a, b])
    with pytest.raises(ValueError, match="single pairs"):
        pad_batch([_pair(B=2)])


def test_bad_config():
    with pytest.raises(ValueError, match="almp"):
        LightGlueStick(almp="fast")
    with pytest.raises(ValueError, match="heads"):
        LightGlueStick(descriptor_dim=30, num_heads=4)


# ------------------------------------------------------------------------------- valid edge cases


def test_zero_keypoints_and_zero_lines_are_valid(model):
    data = _pair(n0=0, l0=0)
    validate_inputs(data, D)
    out = model(data)
    assert out["matches0"].shape == (1, 0) and (out["matches1"] == -1).all()
    assert out["line_matches1"].shape == (1, 2) and (out["line_matches1"] == -1).all()
    data = _pair(l0=0, l1=0)
    out = model(data)
    assert out["line_log_assignment"].shape == (1, 1, 1)
    assert out["line_matches0"].shape == (1, 0)
    # no line keys at all = zero lines
    data = _pair()
    for i in (0, 1):
        for k in ("lines", "lines_junc_idx", "line_scores"):
            del data[f"{k}{i}"]
    out = model(data)
    assert out["line_log_assignment"].shape == (1, 1, 1)


def test_padded_lines_may_hold_any_index(model):
    data = pad_batch([_pair(), _pair(n0=7, l0=1)])
    data["lines_junc_idx0"][1, 1:] = 999  # padded line slots: ignored
    validate_inputs(data, D)
    out = model(data)
    assert (out["line_matches0"][1, 1:] == -1).all()


# --------------------------------------------------------------------------- never in place


def _clone(x):
    if isinstance(x, dict):
        return {k: _clone(v) for k, v in x.items()}
    return x.clone() if torch.is_tensor(x) else x


def _equal(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return torch.equal(a, b) if torch.is_tensor(a) else a == b


@pytest.mark.parametrize("conf", [{}, {"depth_confidence": 0.5, "width_confidence": 0.9}])
def test_inputs_not_modified(conf):
    torch.manual_seed(1)
    model = LightGlueStick(input_dim=D, descriptor_dim=D, n_layers=2, num_heads=2, **conf).eval()
    for data in (_pair(), pad_batch([_pair(), _pair(n0=6, l0=1)]) if not conf else _pair(n1=9)):
        data.pop("view0")  # also the keypoint-extent normalisation
        before = _clone(data)
        model(data)
        assert _equal(data, before)
        train_out = model.train()(data)
        model.eval()
        assert _equal(data, before) and train_out["early_exit_layer_idx"] == 2


def test_keypoints_far_outside_the_image_size_are_refused(model):
    data = _pair()
    data["keypoints1"] = data["keypoints1"].clone()
    data["keypoints1"][0, 3] = torch.tensor([100_000.0, 50.0])  # 1000x the width
    _expect(model, data, ValueError, r"'keypoints1': 1 keypoint\(s\) outside the image.*\(100, 100\).*node 3")
    near = _pair()
    near["keypoints0"] = near["keypoints0"].clone()
    near["keypoints0"][0, :2] = torch.tensor([[-0.5, -0.5], [101.0, 100.5]])  # the border's tolerance
    validate_inputs(near, D)
    masked = _pair()
    masked["keypoints0"] = masked["keypoints0"].clone()
    masked["keypoints0"][0, -1] = 1e6  # a padded node may hold anything
    masked["keypoint_mask0"] = torch.ones(1, 12, dtype=torch.bool)
    masked["keypoint_mask0"][0, -1] = False
    validate_inputs(masked, D)


def test_line_counts_the_memory_cannot_hold_are_refused_before_the_work(model, monkeypatch):
    from lightgluestick.matching import validate as val

    monkeypatch.setattr(val, "free_memory", lambda device=None: 8 << 30)  # an 8 GB machine
    with pytest.raises(ValueError, match=r"100000 x 100000 lines .* needs about 160 GB, more than the 9 GB free.*"
                                         r"at most about \d+ lines .*--max-lines"):
        val.check_matcher_memory((0, 0), (100_000, 100_000))
    val.check_matcher_memory((2048, 2048), (512, 512))  # the usual sizes pass
    data = _pair()
    monkeypatch.setattr(val, "BYTES_PER_PAIR", 1 << 40)  # the forward checks it too
    monkeypatch.setattr(val, "_CHECK_FROM_BYTES", 0)
    _expect(model, data, ValueError, "--max-lines")
