"""The matcher as training uses it: every layer's head outputs, a start at layer ``k`` from cached node
states, and the node states after ``n`` layers.

:class:`TrainableLightGlueStick` is the product's :class:`~lightgluestick.matching.LightGlueStick` (same
parameters, checkpoints and inference forward) with the training entry points on top, composed of the
product's public building blocks (:meth:`~lightgluestick.matching.LightGlueStick.encode`,
:meth:`~lightgluestick.matching.LightGlueStick.run_layer`, :meth:`~lightgluestick.matching.LightGlueStick.heads`,
:meth:`~lightgluestick.matching.LightGlueStick.match_outputs`,
:meth:`~lightgluestick.matching.LightGlueStick.assemble_outputs`). These paths run every layer on every
node: no early exit, no pruning.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from lightgluestick.matching import LightGlueStick
from lightgluestick.matching.lightgluestick import MatchState

__all__ = ["TrainableLightGlueStick", "check_states"]

States = tuple[torch.Tensor, torch.Tensor]


class TrainableLightGlueStick(LightGlueStick):
    """:class:`~lightgluestick.matching.LightGlueStick` with the training outputs (constructor and
    weights as the product's)."""

    def forward(self, data: Mapping[str, Any], return_all_layers: bool = False, *, start_layer: int = 0,
                states: States | None = None) -> dict[str, Any]:
        """The product's forward, or a training forward over every layer.

        Args:
            data: the matcher's input dictionary.
            return_all_layers: disable early exit and pruning and add ``all_log_assignment`` (one
                ``[B, N0 + 1, N1 + 1]`` per layer run, the point head of each layer on that layer's
                descriptors), ``all_line_log_assignment`` (``[B, L0 + 1, L1 + 1]`` per layer) and
                ``all_confidence_logits0/1`` (``[B, N]`` per layer, token-confidence logits of the detached
                descriptors).
            start_layer, states: run only layers ``start_layer .. n_layers - 1``, starting from the node
                states ``states = (desc0 [B, N0, D], desc1 [B, N1, D])`` that enter layer ``start_layer``
                (what :meth:`trunk_states` returns for ``start_layer``) instead of the projected
                descriptors. Early exit and pruning must be off (training mode or ``return_all_layers``).

        Returns:
            the product's output dictionary, plus the ``all_*`` lists with ``return_all_layers``.
        """
        n_layers = self.conf.n_layers
        if isinstance(start_layer, bool) or not isinstance(start_layer, int) or not 0 <= start_layer < n_layers:
            raise ValueError(f"start_layer must be an int in [0, {n_layers}), got {start_layer!r}")
        if start_layer > 0 and states is None:
            raise ValueError("start_layer > 0 needs the node states entering that layer (states=...)")
        if not return_all_layers and states is None:
            return super().forward(data)
        if states is not None and not return_all_layers and not self.training and (
                self.conf.depth_confidence > 0 or self.conf.width_confidence > 0):
            raise ValueError("states=... needs early exit and pruning off (training mode or return_all_layers)")
        st = self.encode(data)
        if states is not None:
            states = check_states(states, data, self.conf.descriptor_dim, self.posenc.Wr.weight.device)
        if st is None:
            return self.empty_output(data)
        if states is not None:  # the trunk's states (cast like the descriptors), not the descriptors
            st.desc0, st.desc1 = self.entering_states(st, states)
        layers = self.run_layers(st, start_layer, n_layers, heads=return_all_layers)
        heads = layers["heads"][-1] if return_all_layers else self.heads(n_layers - 1, st)
        exit_layers = torch.full_like(st.pairs, n_layers)
        pred = self.assemble_outputs(st, [(st.pairs, self.match_outputs(heads, st))], n_layers, exit_layers)
        if return_all_layers:
            pred["all_log_assignment"] = [h.log_assignment for h in layers["heads"]]
            pred["all_line_log_assignment"] = [h.line_log_assignment for h in layers["heads"]]
            pred["all_confidence_logits0"] = layers["logits0"]
            pred["all_confidence_logits1"] = layers["logits1"]
        return pred

    def trunk_states(self, data: Mapping[str, Any], n: int | Sequence[int]):
        """The node states after the first ``n`` layers, ``([B, N0, D], [B, N1, D])`` (``n = 0``: the
        projected, masked descriptors), with early exit and pruning off. ``forward(data,
        start_layer=n, states=trunk_states(data, n))`` equals ``forward(data)`` without them. With a
        sequence of ``n``, one pass returns ``{n: (desc0, desc1)}`` for each."""
        many = isinstance(n, (list, tuple))
        ns = list(n) if many else [n]
        for v in ns:
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < self.conf.n_layers:
                raise ValueError(f"n must be an int in [0, {self.conf.n_layers}), got {v!r}")
        if not ns:
            raise ValueError("n must name at least one layer count")
        wanted = sorted(set(ns))
        st = self.encode(data)
        if st is None:
            out = {j: self._empty_states(data) for j in wanted}
        else:
            out = self.run_layers(st, 0, wanted[-1], capture=wanted)["states"]
        return out if many else out[ns[0]]

    def run_layers(self, st: MatchState, start: int, stop: int, *, heads: bool = False,
                   capture: Sequence[int] = ()) -> dict[str, Any]:
        """Run layers ``start .. stop - 1`` on ``st`` (its node states are updated).

        Args:
            heads: record each layer's :class:`~lightgluestick.matching.lightgluestick.Heads` (``"heads"``)
                and token-confidence logits of the detached descriptors (``"logits0"``, ``"logits1"``).
            capture: layer indices whose entering node states are recorded (``"states"``: ``{j: (desc0,
                desc1)}``); the state entering ``stop`` is recorded when asked for.
        """
        out: dict[str, Any] = {"heads": [], "logits0": [], "logits1": [], "states": {}}
        skip_almp = self.identity_almp_layers()
        for i in range(start, stop):
            if i in capture:
                out["states"][i] = (st.desc0, st.desc1)
            st.desc0, st.desc1 = self.run_layer(i, st, skip_almp[i])
            if heads:
                out["heads"].append(self.heads(i, st))
                out["logits0"].append(self.token_confidence[i].logits(self.head_input(st.desc0)))
                out["logits1"].append(self.token_confidence[i].logits(self.head_input(st.desc1)))
        if stop in capture:
            out["states"][stop] = (st.desc0, st.desc1)
        return out

    def entering_states(self, st: MatchState, states: States) -> States:
        """``states`` in the layers' dtype with the padded rows of ``st`` set to 0."""
        out = []
        for t, mask in zip(states, (st.kmask0, st.kmask1), strict=True):
            t = t.to(self.compute_dtype)
            out.append(t if mask is None else t.masked_fill(~mask[..., None], 0.0))
        return out[0], out[1]

    def _empty_states(self, data: Mapping[str, Any]) -> States:
        B, m = data["keypoints0"].shape[:2]
        n = data["keypoints1"].shape[1]
        ref = self.posenc.Wr.weight
        D = self.conf.descriptor_dim
        return ref.new_zeros((B, m, D)), ref.new_zeros((B, n, D))


def check_states(states: Any, data: Mapping[str, Any], D: int, device: torch.device) -> States:
    """``states`` as a pair of floating tensors ``[B, N0, D]`` / ``[B, N1, D]`` (the sizes of ``data``'s
    keypoints) on ``device``; else ``TypeError`` / ``ValueError``."""
    B, m = data["keypoints0"].shape[:2]
    n = data["keypoints1"].shape[1]
    if not isinstance(states, (tuple, list)) or len(states) != 2:
        raise TypeError(f"states must be a pair (desc0, desc1) of tensors, got {type(states).__name__}")
    for k, (t, size) in enumerate(zip(states, (m, n), strict=True)):
        if not isinstance(t, torch.Tensor) or not t.is_floating_point():
            raise TypeError(f"states[{k}] must be a floating torch.Tensor, got {type(t).__name__}")
        if tuple(t.shape) != (B, size, D):
            raise ValueError(f"states[{k}] must be [B, N{k}, D] = {(B, size, D)}, got {tuple(t.shape)}")
        if t.device != device:
            raise ValueError(f"states[{k}] is on {t.device} but the model is on {device}")
    return states[0], states[1]
