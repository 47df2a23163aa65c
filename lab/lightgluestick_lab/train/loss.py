"""Training losses of LightGlueStick (docs/reference.md §1.4).

* :func:`nll_loss`: the balanced negative log-likelihood of one log-assignment matrix (GF
  ``models/utils/losses.py#L6-74``): positives averaged over their count, the dustbin negatives of
  **both** images pooled into one average, mixed with ``balance`` b = 0.5; labels -2 (ignore) weigh 0.
* :func:`confidence_loss`: BCE of the per-layer confidence logits against "this layer's argmax equals
  the final layer's argmax" (GF matcher ``#L81-107``, ``#L877-883``).
* :func:`matcher_loss`: deep supervision, the plain mean over layers for points and for lines
  (``loss.gamma`` = 1), ``total = (point + line) / 2 + confidence`` (GF matcher ``#L848-899``).
* :func:`assignment_kl` / :func:`distillation_loss` (ours, not the reference's):
  KL(teacher || student) of the keypoints' assignment distributions, ``total += weight * distill``
  (:func:`add_distillation`).

Every function returns per-batch-element values ``[B]``; the loop takes the mean over the batch.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

__all__ = ["nll_weights", "sparse_weights", "nll_loss", "confidence_loss", "matcher_loss", "matcher_val_loss", "assignment_kl",
           "keypoint_rows", "distillation_loss", "add_distillation"]


def _check_labels(log_assignment: torch.Tensor, gt_matches0: torch.Tensor, gt_matches1: torch.Tensor,
                  gt_assignment: torch.Tensor) -> None:
    for name, t in (("log_assignment", log_assignment), ("gt_matches0", gt_matches0),
                    ("gt_matches1", gt_matches1), ("gt_assignment", gt_assignment)):
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if log_assignment.ndim != 3:
        raise ValueError(f"log_assignment must be [B, m+1, n+1], got {tuple(log_assignment.shape)}")
    b, m1, n1 = log_assignment.shape
    if tuple(gt_matches0.shape) != (b, m1 - 1):
        raise ValueError(f"gt_matches0 must be [B, m] = {(b, m1 - 1)}, got {tuple(gt_matches0.shape)}")
    if tuple(gt_matches1.shape) != (b, n1 - 1):
        raise ValueError(f"gt_matches1 must be [B, n] = {(b, n1 - 1)}, got {tuple(gt_matches1.shape)}")
    if tuple(gt_assignment.shape) != (b, m1 - 1, n1 - 1):
        raise ValueError(f"gt_assignment must be [B, m, n] = {(b, m1 - 1, n1 - 1)}, "
                         f"got {tuple(gt_assignment.shape)}")


def nll_weights(gt_matches0: torch.Tensor, gt_matches1: torch.Tensor, gt_assignment: torch.Tensor,
                dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """GT weights ``W [B, m+1, n+1]``: ``W[:m, :n]`` = assignment, ``W[i, n] = [m0_i == -1]``,
    ``W[m, j] = [m1_j == -1]``, everything else (ignored labels -2 included) 0 (§1.4)."""
    b, m = gt_matches0.shape
    n = gt_matches1.shape[1]
    W = torch.zeros(b, m + 1, n + 1, dtype=dtype, device=gt_matches0.device)
    W[:, :m, :n] = gt_assignment.to(dtype)
    W[:, :m, n] = (gt_matches0 == -1).to(dtype)
    W[:, m, :n] = (gt_matches1 == -1).to(dtype)
    return W


def _normalised_weights(W: torch.Tensor, balance: float) -> torch.Tensor:
    """``W`` scaled so that ``-(P * Wn).sum()`` is the balanced NLL: positives by ``b / num_pos``, the
    pooled dustbin negatives by ``(1 - b) / (num_neg0 + num_neg1)`` (each count clamped to >= 1, §1.4)."""
    m, n = W.shape[1] - 1, W.shape[2] - 1
    num_pos = W[:, :m, :n].sum((1, 2)).clamp(min=1.0)
    num_neg = W[:, :m, n].sum(1).clamp(min=1.0) + W[:, m, :n].sum(1).clamp(min=1.0)
    Wn = W.clone()
    Wn[:, :m, :n] *= (balance / num_pos)[:, None, None]
    Wn[:, :m, n] *= ((1.0 - balance) / num_neg)[:, None]
    Wn[:, m, :n] *= ((1.0 - balance) / num_neg)[:, None]
    return Wn


def sparse_weights(Wn: torch.Tensor):
    """The non-zero entries of normalised weights ``Wn [B, m+1, n+1]`` as ``(b, i, j, w)`` (row-major order),
    computed once per batch and reused by every layer (:func:`_weighted_nll`)."""
    b, i, j = torch.nonzero(Wn > 0, as_tuple=True)
    return b, i, j, Wn[b, i, j]


def _weighted_nll(log_assignment: torch.Tensor, sw) -> torch.Tensor:
    # -sum_ij Wn_ij * la_ij over the non-zero weights only (at most m + n + min(m, n) per pair): a gather
    # forward and a scatter backward, instead of full-matrix masked products (the dense form costs
    # 2 temporaries of the assignment's size forward and 3 backward, per layer and per kind, points and lines)
    b, i, j, w = sw
    vals = log_assignment[b, i, j] * w.to(log_assignment.dtype)
    out = log_assignment.new_zeros(log_assignment.shape[0])
    return -out.index_add(0, b, vals)


def nll_loss(
    log_assignment: torch.Tensor,
    gt_matches0: torch.Tensor,
    gt_matches1: torch.Tensor,
    gt_assignment: torch.Tensor,
    balance: float = 0.5,
    weights: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Balanced NLL of one assignment (§1.4).

    ``nll = b * nll_pos + (1 - b) * nll_neg`` with ``nll_pos = -sum(P * W)[:m, :n] / max(num_pos, 1)`` and
    ``nll_neg = -(sum P[:m, n] W[:m, n] + sum P[m, :n] W[m, :n]) / (max(num_neg0, 1) + max(num_neg1, 1))``.

    Args:
        log_assignment: ``[B, m+1, n+1]`` log-probabilities, last row/column = dustbins. Entries of
            padded (masked) nodes may be ``-inf``: they carry weight 0 and are skipped, never ``0 * inf``.
        gt_matches0: ``[B, m]`` int labels (index >= 0, -1 unmatched, -2 ignore).
        gt_matches1: ``[B, n]`` int labels.
        gt_assignment: ``[B, m, n]`` bool positives.
        balance: ``b``.
        weights: precomputed :func:`nll_weights` (reused over layers).

    Returns:
        dict of ``[B]`` tensors: ``nll`` (differentiable), and detached ``nll_pos``, ``nll_neg``,
        ``num_pos``, ``num_neg``.
    """
    _check_labels(log_assignment, gt_matches0, gt_matches1, gt_assignment)
    m, n = gt_matches0.shape[1], gt_matches1.shape[1]
    W = nll_weights(gt_matches0, gt_matches1, gt_assignment, log_assignment.dtype) if weights is None else weights
    W = W.to(log_assignment.dtype)
    nll = _weighted_nll(log_assignment, sparse_weights(_normalised_weights(W, balance)))
    with torch.no_grad():
        sc = torch.where(W > 0, log_assignment, torch.zeros_like(log_assignment)) * W
        num_pos = W[:, :m, :n].sum((1, 2)).clamp(min=1.0)
        num_neg0 = W[:, :m, n].sum(1).clamp(min=1.0)
        num_neg1 = W[:, m, :n].sum(1).clamp(min=1.0)
        nll_pos = -sc[:, :m, :n].sum((1, 2)) / num_pos
        nll_neg = -(sc[:, :m, n].sum(1) + sc[:, m, :n].sum(1)) / (num_neg0 + num_neg1)  # pooled (§1.4)
    return {"nll": nll, "nll_pos": nll_pos, "nll_neg": nll_neg, "num_pos": num_pos,
            "num_neg": (num_neg0 + num_neg1) / 2.0}


def _masked_mean(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return x.mean(-1)
    m = mask.to(x.dtype)
    return (x * m).sum(-1) / m.sum(-1).clamp(min=1.0)


def confidence_loss(
    confidence_logits0: Sequence[torch.Tensor],
    confidence_logits1: Sequence[torch.Tensor],
    all_log_assignment: Sequence[torch.Tensor],
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
) -> torch.Tensor:
    """Confidence-classifier loss ``[B]`` (§1.4), averaged over layers ``0 .. n_layers - 2``.

    Args:
        confidence_logits0/1: per layer ``[B, m]`` / ``[B, n]`` logits (at least ``n_layers - 1`` entries;
            entry ``i`` belongs to layer ``i``).
        all_log_assignment: per layer ``[B, m+1, n+1]``; the last one is the final layer.
        mask0/1: optional ``[B, m]`` / ``[B, n]`` bool, True = real node (padding is left out of the means).
    """
    L = len(all_log_assignment)
    if L < 2:
        b = all_log_assignment[0].shape[0]
        return all_log_assignment[0].new_zeros(b)
    if len(confidence_logits0) < L - 1 or len(confidence_logits1) < L - 1:
        raise ValueError(f"need {L - 1} confidence logits per image, got "
                         f"{len(confidence_logits0)} and {len(confidence_logits1)}")
    final = all_log_assignment[-1].detach()
    B, m, n = final.shape[0], final.shape[1] - 1, final.shape[2] - 1
    # padded entries of the matcher's log-assignment hold 0 (the largest log-probability): keep them
    # out of the argmaxes, the dustbins stay in
    ones = torch.ones(B, 1, dtype=torch.bool, device=final.device)
    cols = torch.cat([mask1.bool(), ones], 1) if mask1 is not None else None  # [B, n+1]
    rows = torch.cat([mask0.bool(), ones], 1) if mask0 is not None else None  # [B, m+1]
    # one mask for both argmaxes (one masked copy per layer, not two): masking the padded
    # rows too changes only the argmaxes of padded rows / columns, which the masked means leave out
    pad = None
    if cols is not None or rows is not None:
        c = cols if cols is not None else torch.ones(B, n + 1, dtype=torch.bool, device=final.device)
        r = rows if rows is not None else torch.ones(B, m + 1, dtype=torch.bool, device=final.device)
        pad = ~(r[:, :, None] & c[:, None, :])

    def argmaxes(la: torch.Tensor):
        if pad is not None:
            la = la.masked_fill(pad, float("-inf"))
        return la[:, :m, :].argmax(-1), la[:, :, :n].argmax(-2)  # dustbin column / row included

    am0_final, am1_final = argmaxes(final)
    total = final.new_zeros(B)
    for i in range(L - 1):
        am0, am1 = argmaxes(all_log_assignment[i].detach())
        t0 = (am0 == am0_final).to(final.dtype)
        t1 = (am1 == am1_final).to(final.dtype)
        l0 = F.binary_cross_entropy_with_logits(confidence_logits0[i].to(final.dtype), t0, reduction="none")
        l1 = F.binary_cross_entropy_with_logits(confidence_logits1[i].to(final.dtype), t1, reduction="none")
        total = total + (_masked_mean(l0, mask0) + _masked_mean(l1, mask1)) / 2.0
    return total / (L - 1)


def _layers_nll(layers: Sequence[torch.Tensor], m0, m1, assignment, balance) -> dict[str, torch.Tensor]:
    for la in layers:
        _check_labels(la, m0, m1, assignment)
    W = nll_weights(m0, m1, assignment, layers[-1].dtype)  # computed once, reused for every layer (§1.4)
    sw = sparse_weights(_normalised_weights(W, balance))
    per_layer = [_weighted_nll(la, sw) for la in layers]
    mean = torch.stack(per_layer, 0).mean(0)
    last = nll_loss(layers[-1].detach(), m0, m1, assignment, balance, weights=W)  # components, for the logs
    return {"mean": mean, "last": per_layer[-1], "last_pos": last["nll_pos"], "last_neg": last["nll_neg"]}


def matcher_loss(pred: dict, batch: dict, balance: float = 0.5, with_confidence: bool = True) -> dict[str, torch.Tensor]:
    """Training loss of a LightGlueStick forward with ``return_all_layers=True`` (§1.4).

    Args:
        pred: model output with ``all_log_assignment`` and ``all_line_log_assignment`` (lists of
            ``[B, N0+1, N1+1]`` / ``[B, L0+1, L1+1]``), and ``all_confidence_logits0/1`` (lists of ``[B, N]``).
        batch: ``gt_matches0/1`` ``[B, N]``, ``gt_assignment`` ``[B, N0, N1]``, ``gt_line_matches0/1``,
            ``gt_line_assignment``; optional ``keypoint_mask0/1`` for the confidence means.

    Returns:
        dict of ``[B]`` tensors: ``total``, ``point`` / ``line`` (mean over layers), ``point_last`` /
        ``line_last``, ``confidence``.
    """
    for k in ("all_log_assignment", "all_line_log_assignment"):
        if k not in pred or len(pred[k]) == 0:
            raise KeyError(f"the model output lacks {k!r}: call the model with return_all_layers=True")
    p = _layers_nll(pred["all_log_assignment"], batch["gt_matches0"], batch["gt_matches1"],
                    batch["gt_assignment"], balance)
    ln = _layers_nll(pred["all_line_log_assignment"], batch["gt_line_matches0"], batch["gt_line_matches1"],
                     batch["gt_line_assignment"], balance)
    total = (p["mean"] + ln["mean"]) / 2.0
    out = {"point": p["mean"], "line": ln["mean"], "point_last": p["last"], "line_last": ln["last"],
           "point_nll_pos": p["last_pos"], "point_nll_neg": p["last_neg"],
           "line_nll_pos": ln["last_pos"], "line_nll_neg": ln["last_neg"]}
    if with_confidence and "all_confidence_logits0" in pred:
        conf = confidence_loss(pred["all_confidence_logits0"], pred["all_confidence_logits1"],
                               pred["all_log_assignment"], batch.get("keypoint_mask0"),
                               batch.get("keypoint_mask1"))
        out["confidence"] = conf
        total = total + conf
    out["total"] = total
    return out


def matcher_val_loss(pred: dict, batch: dict, balance: float = 0.5) -> torch.Tensor:
    """Validation loss ``[B]``: ``(point + line) / 2`` of the final layer only, no confidence term, as the
    reference's eval-mode loss (docs/reference.md §1 addenda; its best-checkpoint key)."""
    la = pred["all_log_assignment"][-1] if "all_log_assignment" in pred else pred["log_assignment"]
    lla = pred["all_line_log_assignment"][-1] if "all_line_log_assignment" in pred else pred["line_log_assignment"]
    p = nll_loss(la, batch["gt_matches0"], batch["gt_matches1"], batch["gt_assignment"], balance)["nll"]
    ln = nll_loss(lla, batch["gt_line_matches0"], batch["gt_line_matches1"], batch["gt_line_assignment"],
                  balance)["nll"]
    return (p + ln) / 2.0


# ------------------------------------------------------------------------------------------ distillation
def assignment_kl(student: torch.Tensor, teacher: torch.Tensor, row_mask: torch.Tensor | None = None,
                  col_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over rows of KL(teacher row || student row), ``[B]``.

    A row ``i < m`` of a LightGlue log-assignment is not a distribution (double softmax times the two
    matchabilities), so each row is normalised over its entries: ``p(j | i) = softmax_j la[i, j]`` over
    the real columns ``j < n`` (``col_mask``) and the dustbin column ``n``. Then
    ``KL_i = sum_j p_t(j | i) (log p_t(j | i) - log p_s(j | i))`` and the result is the mean of ``KL_i``
    over the rows where ``row_mask`` (0 for a pair without such rows). The dustbin row ``m`` is not used.

    Args:
        student, teacher: ``[B, m+1, n+1]`` log-assignments (dustbins last); the student's carries the
            gradient, the teacher's is treated as a constant (detached). Padded entries may hold any
            value (0, -inf): they are masked.
        row_mask: ``[B, m]`` bool rows to average over (default all).
        col_mask: ``[B, n]`` bool real columns (default all); the dustbin column is always in.
    """
    for name, t in (("student", student), ("teacher", teacher)):
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if student.ndim != 3 or student.shape != teacher.shape:
        raise ValueError(f"student and teacher must be equal [B, m+1, n+1] shapes, got "
                         f"{tuple(student.shape)} and {tuple(teacher.shape)}")
    B, m, n = student.shape[0], student.shape[1] - 1, student.shape[2] - 1
    for name, mk, size in (("row_mask", row_mask, m), ("col_mask", col_mask, n)):
        if mk is not None and tuple(mk.shape) != (B, size):
            raise ValueError(f"{name} must be [B, {size}] = {(B, size)}, got {tuple(mk.shape)}")
    dev = student.device
    cols = torch.ones(B, n + 1, dtype=torch.bool, device=dev)
    if col_mask is not None:
        cols[:, :n] = col_mask.bool()
    s = student[:, :m].float().masked_fill(~cols[:, None, :], float("-inf"))
    t = teacher[:, :m].detach().float().masked_fill(~cols[:, None, :], float("-inf"))
    logp_s = torch.log_softmax(s, -1)
    logp_t = torch.log_softmax(t, -1)
    keep = cols[:, None, :] & (logp_t > float("-inf"))  # p_t = 0 entries contribute 0 (0 log 0 = 0)
    term = torch.where(keep, logp_t.exp() * (logp_t - logp_s), torch.zeros_like(logp_s))
    kl_rows = term.sum(-1)  # [B, m]
    return _masked_mean(kl_rows, row_mask)


def keypoint_rows(batch: dict, i: int, n: int) -> torch.Tensor | None:
    """``[B, n]`` bool: real node slots of image ``i`` that are keypoints, not junctions (rows
    ``>= num_junctions{i}``); None when the batch has neither a mask nor junction counts."""
    mask = batch.get(f"keypoint_mask{i}")
    nj = batch.get(f"num_junctions{i}")
    if mask is None and nj is None:
        return None
    dev = batch[f"keypoints{i}"].device
    out = torch.ones(batch[f"keypoints{i}"].shape[0], n, dtype=torch.bool, device=dev) if mask is None \
        else mask.bool()[:, :n].clone()
    if nj is not None:
        out &= torch.arange(n, device=dev)[None] >= nj.to(dev).reshape(-1, 1)
    return out


def distillation_loss(student_layers: Sequence[torch.Tensor], teacher_layers: Sequence[torch.Tensor],
                      batch: dict, symmetric: bool = True) -> torch.Tensor:
    """The distillation term ``[B]``: the mean over layers of :func:`assignment_kl` of the student's and
    the teacher's point log-assignment of that layer.

    Rows: image 0's keypoints (:func:`keypoint_rows`: junction rows, which the line layers are meant to
    change, and padding are left out), over image 1's real nodes + the dustbin. With ``symmetric`` the
    same for image 1's keypoints over image 0's nodes + dustbin (the transposed matrices), and the two
    directions are averaged.

    Args:
        student_layers, teacher_layers: ``n_layers`` x ``[B, N0+1, N1+1]`` (``all_log_assignment``);
            the teacher's is paired with the student's layer by layer (equal depth required).
        batch: ``keypoint_mask{i}`` ``[B, N]`` and ``num_junctions{i}`` ``[B]`` (optional, see above).
    """
    if len(student_layers) != len(teacher_layers) or not student_layers:
        raise ValueError(f"need as many teacher layers as student layers, got {len(teacher_layers)} "
                         f"and {len(student_layers)}")
    m, n = student_layers[0].shape[1] - 1, student_layers[0].shape[2] - 1
    rows0, rows1 = keypoint_rows(batch, 0, m), keypoint_rows(batch, 1, n)
    mask0, mask1 = batch.get("keypoint_mask0"), batch.get("keypoint_mask1")
    per_layer = []
    for s, t in zip(student_layers, teacher_layers, strict=True):
        kl = assignment_kl(s, t, rows0, mask1)
        if symmetric:
            kl = (kl + assignment_kl(s.transpose(1, 2), t.transpose(1, 2), rows1, mask0)) / 2.0
        per_layer.append(kl)
    return torch.stack(per_layer, 0).mean(0)


def add_distillation(losses: dict[str, torch.Tensor], pred: dict, teacher_pred: dict, batch: dict,
                     weight: float) -> dict[str, torch.Tensor]:
    """``losses`` (from :func:`matcher_loss`) with ``distill`` ``[B]`` added and ``total += weight * distill``;
    a new dict."""
    d = distillation_loss(pred["all_log_assignment"], [t.float() for t in teacher_pred["all_log_assignment"]],
                          batch)
    out = dict(losses)
    out["distill"] = d
    out["total"] = losses["total"] + float(weight) * d
    return out
