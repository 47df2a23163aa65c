"""The losses of docs/reference.md §1.4 against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from lightgluestick_lab.train.loss import confidence_loss, matcher_loss, nll_loss, nll_weights

LOG2 = math.log(2.0)


def _P(entries):
    """3x3 log-assignment (m = n = 2 plus dustbins) with the given probabilities, -inf elsewhere is not
    needed: unweighted entries do not enter the loss, so fill them with log(0.1)."""
    P = torch.full((1, 3, 3), math.log(0.1), dtype=torch.float64)
    for (i, j), p in entries.items():
        P[0, i, j] = math.log(p)
    return P


def test_nll_2x2_hand_computed():
    # node 0 of image 0 matches node 0 of image 1; node 1 of image 0 is unmatched (-1);
    # node 1 of image 1 is ignored (-2).
    P = _P({(0, 0): 0.5, (1, 2): 0.25, (2, 1): 0.125})
    m0 = torch.tensor([[0, -1]])
    m1 = torch.tensor([[0, -2]])
    A = torch.tensor([[[True, False], [False, False]]])
    out = nll_loss(P, m0, m1, A)
    # W: W[0,0] = 1 (positive), W[1,2] = 1 (row 1 -> dustbin), W[2,1] = 0 (ignored).
    # nll_pos = -log(0.5) / 1 = log 2
    # nll_neg = -(log(0.25) + 0) / (num_neg0 = 1 + num_neg1 = max(0, 1) = 1) = 2 log 2 / 2 = log 2
    # nll = 0.5 * log 2 + 0.5 * log 2 = log 2
    assert out["nll_pos"].item() == pytest.approx(LOG2, abs=1e-12)
    assert out["nll_neg"].item() == pytest.approx(LOG2, abs=1e-12)
    assert out["nll"].item() == pytest.approx(LOG2, abs=1e-12)

    # now node 1 of image 1 is unmatched too: the negatives of both images are pooled
    m1 = torch.tensor([[0, -1]])
    out = nll_loss(P, m0, m1, A)
    # nll_neg = -(log 0.25 + log 0.125) / (1 + 1) = (2 + 3) log 2 / 2 = 2.5 log 2
    # nll = 0.5 * log 2 + 0.5 * 2.5 log 2 = 1.75 log 2
    assert out["nll_neg"].item() == pytest.approx(2.5 * LOG2, abs=1e-12)
    assert out["nll"].item() == pytest.approx(1.75 * LOG2, abs=1e-12)
    # balance b = 1 keeps the positives only
    assert nll_loss(P, m0, m1, A, balance=1.0)["nll"].item() == pytest.approx(LOG2, abs=1e-12)


def test_nll_ignores_minus_inf_of_padding_and_no_positive_case():
    P = _P({(0, 2): 0.5, (2, 0): 0.25})
    P[0, 1, :] = -math.inf  # padded row
    P[0, :, 1] = -math.inf  # padded column
    m0 = torch.tensor([[-1, -2]])
    m1 = torch.tensor([[-1, -2]])
    A = torch.zeros(1, 2, 2, dtype=torch.bool)
    out = nll_loss(P, m0, m1, A)
    # no positive: nll_pos = 0 / max(0, 1) = 0; nll_neg = -(log .5 + log .25) / 2 = 1.5 log 2
    assert out["nll_pos"].item() == 0.0
    assert out["nll"].item() == pytest.approx(0.5 * 1.5 * LOG2, abs=1e-12)
    assert torch.isfinite(out["nll"]).all()


def test_weights_and_inputs_untouched():
    m0 = torch.tensor([[1, -1, -2]])
    m1 = torch.tensor([[-2, 0]])
    A = torch.tensor([[[False, True], [False, False], [False, False]]])
    W = nll_weights(m0, m1, A)
    expected = torch.tensor([[[0, 1, 0], [0, 0, 1], [0, 0, 0], [0, 0, 0]]], dtype=torch.float32)
    assert torch.equal(W, expected)
    P = torch.log_softmax(torch.randn(1, 4, 3), -1)
    P0 = P.clone()
    nll_loss(P, m0, m1, A)
    assert torch.equal(P, P0)


def test_bad_shapes():
    P = torch.zeros(1, 3, 3)
    with pytest.raises(ValueError, match="gt_matches0"):
        nll_loss(P, torch.zeros(1, 3, dtype=torch.long), torch.zeros(1, 2, dtype=torch.long),
                 torch.zeros(1, 2, 2, dtype=torch.bool))
    with pytest.raises(TypeError):
        nll_loss(P.numpy(), torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 2, 2))


def test_confidence_loss_hand_computed():
    # final layer: row argmaxes [0, 2(dustbin)], column argmaxes [0, 2(dustbin)]
    final = _P({(0, 0): 0.9, (1, 2): 0.9, (2, 1): 0.9})
    # layer 0 agrees on row 0 and column 0, disagrees on row 1 (argmax col 1) and column 1 (argmax row 1)
    layer0 = _P({(0, 0): 0.9, (1, 1): 0.9})
    logits0 = [torch.tensor([[0.0, 0.0]], dtype=torch.float64)]
    logits1 = [torch.tensor([[math.log(3.0), 0.0]], dtype=torch.float64)]
    loss = confidence_loss(logits0, logits1, [layer0, final])
    # image 0: BCE(0, 1) = BCE(0, 0) = log 2 -> mean log 2
    # image 1: targets [1, 0]; BCE(log 3, 1) = -log(3/4); BCE(0, 0) = log 2 -> mean (log(4/3) + log 2) / 2
    expected = (LOG2 + (math.log(4 / 3) + LOG2) / 2) / 2
    assert loss.item() == pytest.approx(expected, abs=1e-12)
    # padding mask: the masked second node of image 1 is left out
    loss_m = confidence_loss(logits0, logits1, [layer0, final], None, torch.tensor([[True, False]]))
    assert loss_m.item() == pytest.approx((LOG2 + math.log(4 / 3)) / 2, abs=1e-12)


def test_matcher_loss_layers_mean():
    P_a = _P({(0, 0): 0.5, (1, 2): 0.25, (2, 1): 0.125})  # nll 1.75 log 2 with the labels below
    P_b = _P({(0, 0): 0.25, (1, 2): 0.25, (2, 1): 0.25})  # nll 0.5 * 2 log 2 + 0.5 * 2 log 2 = 2 log 2
    m0, m1 = torch.tensor([[0, -1]]), torch.tensor([[0, -1]])
    A = torch.tensor([[[True, False], [False, False]]])
    batch = {"gt_matches0": m0, "gt_matches1": m1, "gt_assignment": A,
             "gt_line_matches0": m0, "gt_line_matches1": m1, "gt_line_assignment": A}
    pred = {"all_log_assignment": [P_a, P_b], "all_line_log_assignment": [P_b, P_b]}
    out = matcher_loss(pred, batch)
    assert out["point"].item() == pytest.approx((1.75 + 2.0) / 2 * LOG2, abs=1e-12)
    assert out["line"].item() == pytest.approx(2.0 * LOG2, abs=1e-12)
    assert out["total"].item() == pytest.approx(((1.875 + 2.0) / 2) * LOG2, abs=1e-12)
    with pytest.raises(KeyError, match="return_all_layers"):
        matcher_loss({"log_assignment": P_a}, batch)


def test_confidence_targets_ignore_padded_zeros():
    # the matcher writes 0 (the largest log-probability) into padded entries; with the masks they must not
    # win the argmax. Row 0 of the final layer prefers the dustbin (log 0.5 > log 0.1), layer 0 prefers
    # column 0: they disagree, whatever the padded column 1 holds.
    final = _P({(0, 2): 0.5})
    layer0 = _P({(0, 0): 0.5})
    final[0, :, 1] = 0.0
    layer0[0, :, 1] = 0.0
    logits0 = [torch.tensor([[0.0, 0.0]], dtype=torch.float64)]
    logits1 = [torch.tensor([[0.0, 0.0]], dtype=torch.float64)]
    m0 = torch.tensor([[True, False]])
    m1 = torch.tensor([[True, False]])
    # image 0 row 0: disagree -> target 0 -> BCE(0, 0) = log 2; image 1 column 0: final argmax over rows
    # [0.1, 0.1, 0.1] (tie -> row 0) in both layers -> agree -> BCE(0, 1) = log 2. Loss = log 2 either way,
    # so check the targets through a logit that separates them: logit0 = +3 on row 0 of image 0.
    logits0 = [torch.tensor([[3.0, 0.0]], dtype=torch.float64)]
    loss = confidence_loss(logits0, logits1, [layer0, final], m0, m1)
    bce_neg = math.log1p(math.exp(3.0))  # BCE(3, target 0)
    assert loss.item() == pytest.approx((bce_neg + LOG2) / 2, abs=1e-12)
    # without the masks the padded column 1 (value 0) would be every row's argmax -> target 1
    loss_nomask = confidence_loss(logits0, logits1, [layer0, final])
    assert loss_nomask.item() != pytest.approx(loss.item())


def test_sparse_nll_equals_the_dense_weighted_sum_and_its_gradient():
    """The NLL sums only the non-zero weights; the value and the gradient are the dense
    ``-sum(Wn * la)`` (padded entries -inf, weight 0)."""
    from lightgluestick_lab.train.loss import _normalised_weights, sparse_weights

    torch.manual_seed(3)
    B, m, n = 3, 7, 6
    m0 = torch.randint(-2, n, (B, m))
    m0[:, :3] = torch.tensor([0, 1, 2])  # three positives per pair
    m0[:, 3:] = torch.where(m0[:, 3:] >= 0, torch.full_like(m0[:, 3:], -1), m0[:, 3:])
    A = torch.zeros(B, m, n, dtype=torch.bool)
    A[:, 0, 0] = A[:, 1, 1] = A[:, 2, 2] = True
    m1 = torch.full((B, n), -1)
    m1[:, :3] = torch.tensor([0, 1, 2])
    m1[1, 5] = -2
    la = torch.log_softmax(torch.randn(B, m + 1, n + 1), -1)
    la[2, 6, :] = float("-inf")  # a padded row (label -2 ignores it)
    m0[2, 6] = -2
    la = la.requires_grad_(True)
    W = nll_weights(m0, m1, A)
    Wn = _normalised_weights(W, 0.5)
    dense = -(torch.where(W > 0, la, torch.zeros_like(la)) * Wn).sum((1, 2))
    got = nll_loss(la, m0, m1, A)["nll"]
    assert torch.allclose(got, dense, rtol=1e-6, atol=1e-7)
    g_dense, = torch.autograd.grad(dense.sum(), la, retain_graph=True)
    g, = torch.autograd.grad(got.sum(), la)
    assert torch.allclose(g, g_dense) and torch.isfinite(g).all()
    b, i, j, w = sparse_weights(Wn)
    assert len(b) == int((Wn > 0).sum()) and torch.all(w > 0)
