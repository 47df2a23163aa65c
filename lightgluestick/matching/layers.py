"""Building blocks of the LightGlueStick matcher, named after the paper's terms.

Every block reproduces the numerics of the official implementation
(``aubingazhib/LightGlueStick@98630b9:lightgluestick/lightgluestick.py``, cited below as ``LGS #Lx``;
facts in ``docs/reference.md`` §5.2-§5.5) and extends it where the official code
breaks: padded batches with masks, any number of junctions, zero lines, any device.

Shapes: ``B`` pairs, ``N`` nodes per image (the ``J`` line junctions first, then plain keypoints),
``L`` lines, ``D`` descriptor channels, ``H`` heads of ``d = D / H`` channels, ``K`` slots of the
padded ALMP neighbour table.

Masks: ``True`` means "a real entry". ``node_mask`` ``[B, N]`` and ``line_mask`` ``[B, L]`` are
``None`` when nothing is padded (the fast path, identical to the official code).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "normalize_keypoints", "rotate_half", "apply_rotary", "LearnableFourierPositionalEncoding",
    "TokenConfidence", "SelfBlock", "LineLayer", "CrossBlock", "TransformerLayer", "LineGraph",
    "build_line_graph", "neighbour_attention", "sigmoid_log_double_softmax", "MatchAssignment",
    "filter_matches",
]


# ---------------------------------------------------------------------------------------------
# Positional encoding
# ---------------------------------------------------------------------------------------------


def normalize_keypoints(
    kpts: torch.Tensor, size: torch.Tensor | None = None, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """``kpts`` ``[B, N, 2]`` (x, y) pixels mapped to roughly ``[-1, 1]``, dtype kept:
    ``k' = (k - size / 2) / (max(size) / 2)`` (docs/reference.md §5.2, LGS #L33-44).

    ``size``: ``(W, H)`` as ``[B, 2]``, ``[1, 2]`` or ``[2]``; None: the official fallback (the official
    demo passes no size), ``size = 1 + max(kpts) - min(kpts)`` per image and axis over the real nodes,
    shift still ``size / 2`` (not the bounding box centre). ``mask`` ``[B, N]``: real nodes; padded rows
    are 0 in the result.
    """
    if size is None:
        if mask is None:
            size = 1 + kpts.max(-2).values - kpts.min(-2).values
        else:
            m = mask[..., None]
            hi = kpts.masked_fill(~m, float("-inf")).amax(-2)
            lo = kpts.masked_fill(~m, float("inf")).amin(-2)
            size = 1 + hi - lo
            size = torch.where(torch.isfinite(size), size, torch.ones_like(size))
    else:
        size = torch.as_tensor(size).to(kpts)
    shift = size / 2
    scale = size.max(-1).values / 2
    out = (kpts - shift[..., None, :]) / scale[..., None, None]
    if mask is not None:
        out = out.masked_fill(~mask[..., None], 0.0)
    return out


def rotate_half(x: torch.Tensor) -> torch.Tensor:
    """Rotate adjacent channel pairs: ``(t_2k, t_2k+1) -> (-t_2k+1, t_2k)`` (interleaved, LGS #L47-50)."""
    x = x.unflatten(-1, (-1, 2))
    x1, x2 = x.unbind(dim=-1)
    return torch.stack((-x2, x1), dim=-1).flatten(start_dim=-2)


def apply_rotary(freqs: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Rotary encoding ``t * cos + rotate_half(t) * sin``; ``freqs`` = ``[2, B, 1, N, d]``."""
    return (t * freqs[0]) + (rotate_half(t) * freqs[1])


class LearnableFourierPositionalEncoding(nn.Module):
    """Learnable Fourier features used as rotary frequencies (docs/reference.md §5.2, LGS #L72-85).

    ``Wr``: Linear(M -> F/2, no bias). The cosines and sines are repeated pairwise
    (``c0, c0, c1, c1, ...``) to the head dimension, shared by all heads.
    """

    def __init__(self, M: int, dim: int, F_dim: int | None = None, gamma: float = 1.0) -> None:
        super().__init__()
        F_dim = F_dim if F_dim is not None else dim
        self.gamma = gamma
        self.Wr = nn.Linear(M, F_dim // 2, bias=False)
        nn.init.normal_(self.Wr.weight.data, mean=0, std=self.gamma**-2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, N, M]`` normalised positions -> ``[2, B, 1, N, F]`` (cos, sin)."""
        projected = self.Wr(x)
        emb = torch.stack([torch.cos(projected), torch.sin(projected)], 0).unsqueeze(-3)
        # a non-negative dim: the TorchScript ONNX exporter's repeat_interleave rewrites a negative dim in
        # place, which corrupts the -1 constant that the traced graph shares with every later op
        return emb.repeat_interleave(2, dim=emb.dim() - 1)


class TokenConfidence(nn.Module):
    """Per-token confidence used for early exit and pruning (LGS #L88-99): Linear(D, 1) + sigmoid,
    on *detached* descriptors."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.token = nn.Sequential(nn.Linear(dim, 1), nn.Sigmoid())

    def logits(self, desc: torch.Tensor) -> torch.Tensor:
        """``[B, N, D]`` -> ``[B, N]`` logits before the sigmoid (descriptors detached)."""
        return self.token[0](desc.detach()).squeeze(-1)

    def forward(self, desc0: torch.Tensor, desc1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.token(desc0.detach()).squeeze(-1), self.token(desc1.detach()).squeeze(-1)


# ---------------------------------------------------------------------------------------------
# Attention blocks
# ---------------------------------------------------------------------------------------------


def _ffn(dim: int) -> nn.Sequential:
    # keys ffn.0 / ffn.1 (LayerNorm, affine) / ffn.3; GELU is the exact (erf) one (docs/reference.md §5.3)
    return nn.Sequential(
        nn.Linear(2 * dim, 2 * dim),
        nn.LayerNorm(2 * dim, elementwise_affine=True),
        nn.GELU(),
        nn.Linear(2 * dim, dim),
    )


class SelfBlock(nn.Module):
    """Self-attention with rotary encoding (docs/reference.md §5.3, LGS #L151-183).

    ``Wqkv`` is interleaved: output channel ``h * 3d + c * 3 + {q, k, v}``.
    Update: ``x + ffn([x, out_proj(attn)])``.
    """

    def __init__(self, embed_dim: int, num_heads: int, bias: bool = True) -> None:
        super().__init__()
        if embed_dim % num_heads != 0:
            raise ValueError(f"embed_dim {embed_dim} is not divisible by num_heads {num_heads}")
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.head_dim = embed_dim // num_heads
        self.Wqkv = nn.Linear(embed_dim, 3 * embed_dim, bias=bias)
        self.out_proj = nn.Linear(embed_dim, embed_dim, bias=bias)
        self.ffn = _ffn(embed_dim)

    def qkv(self, x: torch.Tensor, encoding: torch.Tensor):
        """``[B, N, D]`` -> rotated q, k and v, each ``[B, H, N, d]`` (contiguous, as LGS #L139)."""
        qkv = self.Wqkv(x).unflatten(-1, (self.num_heads, -1, 3)).transpose(1, 2)
        q, k, v = qkv[..., 0], qkv[..., 1], qkv[..., 2]
        q = apply_rotary(encoding, q)
        k = apply_rotary(encoding, k)
        return q.contiguous(), k.contiguous(), v.contiguous()

    def update(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """Residual update from the attention context ``[B, H, N, d]``."""
        message = self.out_proj(context.transpose(1, 2).flatten(start_dim=-2))
        return x + self.ffn(torch.cat([x, message], -1))

    def forward(
        self, x: torch.Tensor, encoding: torch.Tensor, key_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``x`` ``[B, N, D]``, ``encoding`` ``[2, B, 1, N, d]``, ``key_mask`` ``[B, 1, 1, N]`` bool."""
        q, k, v = self.qkv(x, encoding)
        context = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask)
        return self.update(x, context)


class LineGraph(NamedTuple):
    """The junction graph used by ALMP, built once per forward by :func:`build_line_graph`.

    Attributes:
        num_rows: ``J`` = the largest number of junctions in the batch (rows ``[0, J)`` of the nodes).
        nbr: ``[B, J, K]`` int64 neighbour table (self included), or ``None`` in dense mode.
        nbr_mask: ``[B, J, K]`` bool, valid slots of ``nbr``.
        dense_mask: ``[B, 1, J, J]`` bool attention mask (dense mode only).
        row_mask: ``[B, J, 1]`` bool, rows that are junctions of their pair (``None``: all rows are).
    """

    num_rows: int
    nbr: torch.Tensor | None
    nbr_mask: torch.Tensor | None
    dense_mask: torch.Tensor | None
    row_mask: torch.Tensor | None

    def index_batch(self, index: torch.Tensor) -> LineGraph:
        """The graph of the pairs ``index`` (a 1-D int64 tensor)."""

        def sel(t):
            return None if t is None else t.index_select(0, index)

        return LineGraph(self.num_rows, sel(self.nbr), sel(self.nbr_mask), sel(self.dense_mask), sel(self.row_mask))


def build_line_graph(
    lines_junc_idx: torch.Tensor, line_mask: torch.Tensor | None = None, dense: bool = False,
    dense_below: int = 0,
) -> LineGraph:
    """Neighbourhoods of the ALMP line layer (docs/reference.md §5.4, LGS #L57-69): a junction attends to
    itself and to the other endpoint of every line through it, repeated lines counting once (the official
    mask is boolean). Pair ``b`` has ``J_b = max(lines_junc_idx[b]) + 1`` junction rows over its real lines.

    Args:
        lines_junc_idx: ``[B, L, 2]`` int node index of each endpoint.
        line_mask: ``[B, L]`` bool, real lines (padded lines are ignored, whatever their indices).
        dense: build the dense ``[B, 1, J, J]`` mask (the reference form) instead of the
            ``[B, J, K]`` neighbour table (``K`` = max degree + 1, linear in the number of lines).
        dense_below: also build the dense mask when ``J <= dense_below`` (small graphs, where the
            fused dense kernel is faster; 0 = never).
    """
    B, L, _ = lines_junc_idx.shape
    device = lines_junc_idx.device
    idx = lines_junc_idx.long()
    if line_mask is None:
        valid = torch.ones((B, L), dtype=torch.bool, device=device)
    else:
        valid = line_mask.bool()
    idx = torch.where(valid[..., None], idx, torch.full_like(idx, -1))
    if L == 0:
        return LineGraph(0, None, None, None, None)
    jb = idx.flatten(1).amax(1) + 1  # [B], 0 for pairs without lines
    J = int(jb.max())
    if J <= 0:
        return LineGraph(0, None, None, None, None)
    rows = torch.arange(J, device=device)
    row_mask = None if bool((jb == J).all()) else (rows[None] < jb[:, None])[..., None]

    a, b = idx[..., 0], idx[..., 1]
    selfs = rows[None].expand(B, J)
    src = torch.cat([a, b, selfs], 1)
    dst = torch.cat([b, a, selfs], 1)
    ev = torch.cat([valid, valid, torch.ones((B, J), dtype=torch.bool, device=device)], 1)
    bid = torch.arange(B, device=device)[:, None].expand_as(src)
    bid, src, dst = bid[ev], src[ev], dst[ev]
    if dense or J <= dense_below:
        mask = torch.zeros((B, J, J), dtype=torch.bool, device=device)
        mask[bid, src, dst] = True
        return LineGraph(J, None, None, mask[:, None], row_mask)
    # unique (pair, src, dst) edges, sorted by (pair, src): each row's neighbours are contiguous
    key = torch.unique((bid * J + src) * J + dst)
    group = torch.div(key, J, rounding_mode="floor")  # = pair * J + src
    dst = key - group * J
    counts = torch.bincount(group, minlength=B * J)
    K = int(counts.max())
    start = torch.cumsum(counts, 0) - counts
    pos = torch.arange(key.numel(), device=device) - start[group]
    nbr = torch.zeros((B * J, K), dtype=torch.long, device=device)
    nbr_mask = torch.zeros((B * J, K), dtype=torch.bool, device=device)
    nbr[group, pos] = dst
    nbr_mask[group, pos] = True
    return LineGraph(J, nbr.view(B, J, K), nbr_mask.view(B, J, K), None, row_mask)


def neighbour_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, nbr: torch.Tensor, nbr_mask: torch.Tensor
) -> torch.Tensor:
    """Sparse attention over a padded neighbour table, equal to the masked dense SDPA: ``[B, J, H, d]``
    context of the junction rows ``q, k, v`` ``[B, J, H, d]`` (q and k rotated) over the neighbour rows
    ``nbr`` ``[B, J, K]`` int64, valid slots ``nbr_mask`` (at least one per row; self is always there).
    Cost and memory ``O(B J K H d)``: linear in the number of lines."""
    B, J, H, d = k.shape
    K = nbr.shape[-1]
    if B == 1:
        flat = nbr.reshape(-1)
    else:
        flat = (nbr + torch.arange(B, device=nbr.device)[:, None, None] * J).reshape(-1)
    # row gathers on contiguous 2-D [B*J, H*d] tables (a strided 3-D source is several times slower)
    kn = k.contiguous().view(B * J, H * d).index_select(0, flat).view(B, J, K, H, d)
    vn = v.contiguous().view(B * J, H * d).index_select(0, flat).view(B, J, K, H, d)
    # broadcast-multiply and reduce: K is small, so this beats B*J*H tiny matrix products
    sim = (q[:, :, None] * kn).sum(-1) * (d**-0.5)  # [B, J, K, H]
    sim = sim.masked_fill(~nbr_mask[..., None], float("-inf"))
    attn = sim.softmax(2)
    return (attn[..., None] * vn).sum(2)


class LineLayer(SelfBlock):
    """Attentional Line Message Passing (ALMP): a second, independently weighted self-attention
    block run on the junction rows only, each junction attending to itself and its line
    neighbours (docs/reference.md §5.4, LGS #L186-220, #L300-306). Same rotary encoding as the
    self block, restricted to the junction rows."""

    _zero_update: bool | None = None  # the kept zero test of is_identity (None: not made yet)

    def is_identity(self) -> bool:
        """True when the layer cannot change its input: the last linear layer of the update MLP is all
        zero (weight and bias), so ``x + ffn([x, message]) == x`` for finite ``x``, and no gradient can
        reach it (grad mode off, or that linear layer frozen). LightGlue weights converted to
        LightGlueStick ("LightGlue on endpoints", the default weights) start that way.

        The zero test reads the weights (one host sync) the first time it is needed and is kept until
        the weights may have changed through the module: ``train()`` / ``eval()``, ``to()`` and the
        other device or dtype moves, ``load_state_dict``, or :meth:`forget_identity`. Weights edited in
        place otherwise (e.g. under ``torch.no_grad``) are seen after one of those."""
        params = self.update_weights()
        if torch.is_grad_enabled() and any(p.requires_grad for p in params):
            self.forget_identity()  # a layer gradients reach may be trained: test again when next asked
            return False
        if self._zero_update is None:
            self._zero_update = all(not bool(p.any()) for p in params)
        return self._zero_update

    def update_weights(self) -> list[torch.Tensor]:
        """The parameters of the last linear layer of the update MLP (weight, then bias if any)."""
        lin = self.ffn[-1]
        return [lin.weight] + ([lin.bias] if lin.bias is not None else [])

    def forget_identity(self) -> None:
        """Drop the kept zero test of :meth:`is_identity` (the next call reads the weights again)."""
        self._zero_update = None

    def train(self, mode: bool = True) -> LineLayer:
        self.forget_identity()
        return super().train(mode)

    def _apply(self, fn, recurse: bool = True):  # every device / dtype move of the module
        self.forget_identity()
        return super()._apply(fn, recurse)

    def _load_from_state_dict(self, *args, **kwargs) -> None:  # load_state_dict, of this module or a parent
        self.forget_identity()
        super()._load_from_state_dict(*args, **kwargs)

    def forward(self, x: torch.Tensor, encoding: torch.Tensor, graph: LineGraph) -> torch.Tensor:  # type: ignore[override]
        """``x`` ``[B, N, D]`` all nodes; returns ``x`` with the junction rows updated."""
        J = graph.num_rows
        if J == 0:
            return x
        xj = x[:, :J]
        enc = encoding[..., :J, :]
        if graph.dense_mask is not None:
            q, k, v = self.qkv(xj, enc)
            context = F.scaled_dot_product_attention(q, k, v, attn_mask=graph.dense_mask)
            yj = self.update(xj, context)
        else:
            # rows-first layout [B, J, H, d]: neighbour rows are gathered with one index_select
            qkv = self.Wqkv(xj).unflatten(-1, (self.num_heads, -1, 3))
            enc = enc.transpose(2, 3)  # [2, B, J, 1, d]
            q = apply_rotary(enc, qkv[..., 0])
            k = apply_rotary(enc, qkv[..., 1])
            context = neighbour_attention(q, k, qkv[..., 2], graph.nbr, graph.nbr_mask)
            message = self.out_proj(context.flatten(start_dim=-2))
            yj = xj + self.ffn(torch.cat([xj, message], -1))
        if graph.row_mask is not None:  # rows >= J_b of a pair are not junctions there
            yj = torch.where(graph.row_mask, yj, xj)
        if J == x.shape[1]:
            return yj
        return torch.cat([yj, x[:, J:]], 1)


class CrossBlock(nn.Module):
    """Bidirectional cross-attention with a shared query/key projection (docs/reference.md §5.3,
    LGS #L223-278): ``m0 = softmax_j(s_ij) v1``, ``m1 = softmax_i(s_ij) v0``, ``s = qk0 qk1^T / sqrt(d)``.

    ``impl="sdpa"`` (default) runs two fused SDPA calls; ``impl="einsum"`` computes the similarity
    once and takes both softmaxes (the official CPU path; no mask support).
    """

    def __init__(self, embed_dim: int, num_heads: int, bias: bool = True, impl: str = "sdpa") -> None:
        super().__init__()
        self.heads = num_heads
        dim_head = embed_dim // num_heads
        self.scale = dim_head**-0.5
        self.to_qk = nn.Linear(embed_dim, embed_dim, bias=bias)
        self.to_v = nn.Linear(embed_dim, embed_dim, bias=bias)
        self.to_out = nn.Linear(embed_dim, embed_dim, bias=bias)
        self.ffn = _ffn(embed_dim)
        if impl not in ("sdpa", "einsum"):
            raise ValueError(f"CrossBlock impl must be 'sdpa' or 'einsum', got {impl!r}")
        self.impl = impl

    def forward(
        self,
        x0: torch.Tensor,
        x1: torch.Tensor,
        key_mask0: torch.Tensor | None = None,
        key_mask1: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``x0`` ``[B, N0, D]``, ``x1`` ``[B, N1, D]``; key masks ``[B, 1, 1, N_i]`` bool."""

        def heads(t):
            return t.unflatten(-1, (self.heads, -1)).transpose(1, 2)

        qk0, qk1 = heads(self.to_qk(x0)), heads(self.to_qk(x1))
        v0, v1 = heads(self.to_v(x0)), heads(self.to_v(x1))
        if self.impl == "einsum" and key_mask0 is None and key_mask1 is None:
            s = self.scale**0.5
            qk0, qk1 = qk0 * s, qk1 * s
            sim = torch.einsum("bhid,bhjd->bhij", qk0, qk1)
            attn01 = F.softmax(sim, dim=-1)
            attn10 = F.softmax(sim.transpose(-2, -1).contiguous(), dim=-1)
            m0 = torch.einsum("bhij,bhjd->bhid", attn01, v1)
            m1 = torch.einsum("bhji,bhjd->bhid", attn10.transpose(-2, -1), v0)
        else:
            qk0, qk1, v0, v1 = (t.contiguous() for t in (qk0, qk1, v0, v1))
            m0 = F.scaled_dot_product_attention(qk0, qk1, v1, attn_mask=key_mask1)
            m1 = F.scaled_dot_product_attention(qk1, qk0, v0, attn_mask=key_mask0)
        m0 = self.to_out(m0.transpose(1, 2).flatten(start_dim=-2))
        m1 = self.to_out(m1.transpose(1, 2).flatten(start_dim=-2))
        x0 = x0 + self.ffn(torch.cat([x0, m0], -1))
        x1 = x1 + self.ffn(torch.cat([x1, m1], -1))
        return x0, x1


class TransformerLayer(nn.Module):
    """One layer: self-attention (both images) -> ALMP on the junctions -> cross-attention
    (docs/reference.md §5.3 "Layer order", LGS #L281-308)."""

    def __init__(self, embed_dim: int, num_heads: int, bias: bool = True) -> None:
        super().__init__()
        self.self_attn = SelfBlock(embed_dim, num_heads, bias)
        self.line_layer = LineLayer(embed_dim, num_heads, bias)
        self.cross_attn = CrossBlock(embed_dim, num_heads, bias)

    def forward(
        self,
        desc0: torch.Tensor,
        desc1: torch.Tensor,
        encoding0: torch.Tensor,
        encoding1: torch.Tensor,
        graph0: LineGraph,
        graph1: LineGraph,
        key_mask0: torch.Tensor | None = None,
        key_mask1: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        desc0 = self.self_attn(desc0, encoding0, key_mask0)
        desc1 = self.self_attn(desc1, encoding1, key_mask1)
        desc0 = self.line_layer(desc0, encoding0, graph0)
        desc1 = self.line_layer(desc1, encoding1, graph1)
        return self.cross_attn(desc0, desc1, key_mask0, key_mask1)


# ---------------------------------------------------------------------------------------------
# Assignment heads
# ---------------------------------------------------------------------------------------------


def _pair_masks(mask0: torch.Tensor | None, mask1: torch.Tensor | None, like: torch.Tensor):
    """``(m0 [B, M], m1 [B, N], valid [B, M, N])`` for ``like`` ``[B, M, N]``: None masks as all True."""
    b, m, n = like.shape
    m0 = mask0 if mask0 is not None else like.new_ones((b, m), dtype=torch.bool)
    m1 = mask1 if mask1 is not None else like.new_ones((b, n), dtype=torch.bool)
    return m0, m1, m0[:, :, None] & m1[:, None, :]


def sigmoid_log_double_softmax(sim: torch.Tensor, z0: torch.Tensor, z1: torch.Tensor,
                               mask0: torch.Tensor | None = None,
                               mask1: torch.Tensor | None = None) -> torch.Tensor:
    """Log assignment ``[B, M + 1, N + 1]`` (dustbins last) from similarities ``sim`` ``[B, M, N]`` and
    matchability logits ``z0`` ``[B, M, 1]``, ``z1`` ``[B, N, 1]`` (LGS #L311-323):
    ``P[:M, :N] = log_softmax_rows(S) + log_softmax_cols(S) + logsigmoid(z0_i) + logsigmoid(z1_j)``,
    dustbin column ``logsigmoid(-z0)``, dustbin row ``logsigmoid(-z1)``, corner 0. Entries padded by
    ``mask0`` / ``mask1`` (``[B, M]`` / ``[B, N]`` bool, None: all real) stay out of the softmaxes, hold 0.
    """
    b, m, n = sim.shape
    certainties = F.logsigmoid(z0) + F.logsigmoid(z1).transpose(1, 2)
    d0 = F.logsigmoid(-z0.squeeze(-1))
    d1 = F.logsigmoid(-z1.squeeze(-1))
    valid = None
    if mask0 is not None or mask1 is not None:
        m0, m1, valid = _pair_masks(mask0, mask1, sim)
        # a finite fill keeps fully padded rows free of NaN (in the values and the gradients)
        sim = sim.masked_fill(~valid, torch.finfo(sim.dtype).min)
        d0 = d0.masked_fill(~m0, 0.0)
        d1 = d1.masked_fill(~m1, 0.0)
    scores0 = F.log_softmax(sim, 2)
    scores1 = F.log_softmax(sim.transpose(-1, -2).contiguous(), 2).transpose(-1, -2)
    core = scores0 + scores1 + certainties
    if valid is not None:
        core = torch.where(valid, core, torch.zeros_like(core))
    # assemble out of place: [core | d0] over [d1 | 0]
    top = torch.cat([core, d0[:, :, None].to(core.dtype)], 2)
    bottom = torch.cat([d1.to(core.dtype), core.new_zeros((b, 1))], 1)[:, None, :]
    return torch.cat([top, bottom], 1)


class MatchAssignment(nn.Module):
    """Point and line assignment heads of one layer (docs/reference.md §5.5, LGS #L340-415)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.matchability = nn.Linear(dim, 1, bias=True)
        self.endp_matchability = nn.Linear(dim, 1, bias=True)
        self.final_proj = nn.Linear(dim, dim, bias=True)
        self.final_proj_line = nn.Linear(dim, dim, bias=True)

    def forward(self, desc0: torch.Tensor, desc1: torch.Tensor, mask0: torch.Tensor | None = None,
                mask1: torch.Tensor | None = None) -> torch.Tensor:
        """Point log assignment ``[B, N0 + 1, N1 + 1]`` over all nodes (junctions included).

        ``S = (final_proj(x0) / D^0.25) (final_proj(x1) / D^0.25)^T``, ``z = matchability(x)``.
        """
        mdesc0, mdesc1 = self.final_proj(desc0), self.final_proj(desc1)
        d = mdesc0.shape[-1]
        mdesc0, mdesc1 = mdesc0 / d**0.25, mdesc1 / d**0.25
        sim = torch.einsum("bmd,bnd->bmn", mdesc0, mdesc1)
        z0, z1 = self.matchability(desc0), self.matchability(desc1)
        return sigmoid_log_double_softmax(sim, z0, z1, mask0, mask1)

    def line_assignment(self, desc0: torch.Tensor, desc1: torch.Tensor, lines_junc_idx0: torch.Tensor,
                        lines_junc_idx1: torch.Tensor, line_mask0: torch.Tensor | None = None,
                        line_mask1: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Line log assignment ``[B, L0 + 1, L1 + 1]`` and raw line scores ``[B, L0, L1]`` (LGS #L349-393).

        Endpoint similarity ``s = final_proj_line(x0[a]) . final_proj_line(x1[b]) / sqrt(D)``; line score
        ``0.5 * max(s00 + s11, s01 + s10)`` (either endpoint order); line matchability: the mean of the
        endpoints' ``endp_matchability`` logits. The official code projects the first ``2L`` node rows and
        then gathers; gathering first is the same computation for any junction index.
        ``lines_junc_idx0/1`` ``[B, L, 2]`` int64: padded lines must hold a valid index (e.g. 0).
        """
        B, L0, _ = lines_junc_idx0.shape
        L1 = lines_junc_idx1.shape[1]
        D = desc0.shape[-1]

        def endpoints(desc, idx):
            flat = idx.reshape(B, -1)
            return torch.gather(desc, 1, flat[:, :, None].expand(-1, -1, D))  # [B, 2L, D]

        e0, e1 = endpoints(desc0, lines_junc_idx0), endpoints(desc1, lines_junc_idx1)
        p0, p1 = self.final_proj_line(e0), self.final_proj_line(e1)
        s = torch.einsum("bnd,bmd->bnm", p0, p1) / D**0.5
        s = s.reshape(B, L0, 2, L1, 2)
        raw = 0.5 * torch.maximum(
            s[:, :, 0, :, 0] + s[:, :, 1, :, 1], s[:, :, 0, :, 1] + s[:, :, 1, :, 0]
        )
        z0 = self.endp_matchability(e0).reshape(B, L0, 2).mean(2, keepdim=True)
        z1 = self.endp_matchability(e1).reshape(B, L1, 2).mean(2, keepdim=True)
        scores = sigmoid_log_double_softmax(raw, z0, z1, line_mask0, line_mask1)
        if line_mask0 is not None or line_mask1 is not None:
            raw = raw.masked_fill(~_pair_masks(line_mask0, line_mask1, raw)[2], 0.0)
        return scores, raw

    def get_matchability(self, desc: torch.Tensor) -> torch.Tensor:
        """``sigmoid(matchability(desc))`` ``[B, N]`` (used for pruning)."""
        return torch.sigmoid(self.matchability(desc)).squeeze(-1)


def filter_matches(scores: torch.Tensor, th: float, mask0: torch.Tensor | None = None,
                   mask1: torch.Tensor | None = None):
    """Mutual-nearest-neighbour matches from a log assignment ``scores`` ``[B, M + 1, N + 1]`` (dustbins
    last), kept when ``exp(score) > th`` (docs/reference.md §5.5, LGS #L426-444); ``mask0`` / ``mask1``
    ``[B, M]`` / ``[B, N]`` bool real entries, or None. Returns ``matches0`` ``[B, M]`` int64 (-1 = none),
    ``matches1`` ``[B, N]``, ``mscores0``, ``mscores1`` (mutual-but-rejected entries keep their score,
    padded entries are 0)."""
    b = scores.shape[0]
    m, n = scores.shape[1] - 1, scores.shape[2] - 1
    if m == 0 or n == 0:
        return (
            torch.full((b, m), -1, dtype=torch.long, device=scores.device),
            torch.full((b, n), -1, dtype=torch.long, device=scores.device),
            scores.new_zeros((b, m)),
            scores.new_zeros((b, n)),
        )
    s = scores[:, :-1, :-1]
    if mask0 is not None or mask1 is not None:
        m0_ = mask0 if mask0 is not None else s.new_ones((b, m), dtype=torch.bool)
        m1_ = mask1 if mask1 is not None else s.new_ones((b, n), dtype=torch.bool)
        s = s.masked_fill(~(m0_[:, :, None] & m1_[:, None, :]), float("-inf"))
    max0, max1 = s.max(2), s.max(1)
    m0, m1 = max0.indices, max1.indices
    indices0 = torch.arange(m, device=m0.device)[None]
    indices1 = torch.arange(n, device=m1.device)[None]
    mutual0 = indices0 == m1.gather(1, m0)
    mutual1 = indices1 == m0.gather(1, m1)
    if mask0 is not None:
        mutual0 = mutual0 & mask0
    if mask1 is not None:
        mutual1 = mutual1 & mask1
    max0_exp = max0.values.exp()
    zero = max0_exp.new_tensor(0)
    mscores0 = torch.where(mutual0, max0_exp, zero)
    mscores1 = torch.where(mutual1, mscores0.gather(1, m1), zero)
    valid0 = mutual0 & (mscores0 > th)
    valid1 = mutual1 & valid0.gather(1, m1)
    m0 = torch.where(valid0, m0, -1)
    m1 = torch.where(valid1, m1, -1)
    return m0, m1, mscores0, mscores1


def confidence_threshold(layer_index: int, n_layers: int) -> float:
    """``clip(0.8 + 0.1 exp(-4 l / n_layers), 0, 1)`` (docs/reference.md §5.5, LGS #L760-763)."""
    return min(max(0.8 + 0.1 * math.exp(-4.0 * layer_index / n_layers), 0.0), 1.0)
