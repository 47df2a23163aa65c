"""ONNX export of the LightGlueStick matcher and an onnxruntime matcher with the PyTorch matcher's interface.

The graph (opset 17, batch 1, dynamic ``N`` nodes = ``J`` junctions first, and ``L`` lines) takes
``keypoints0/1`` ``[1, N, 2]`` pixels, ``descriptors0/1`` ``[1, N, D]``, ``lines_junc_idx0/1`` ``[1, L, 2]``
int64 and ``image_size0/1`` ``[1, 2]`` ``(W, H)``, and returns the PyTorch matcher's outputs in
:data:`OUTPUT_NAMES` order (docs/onnx.md). It runs a **fixed depth** (``n_layers``, or ``layers``): early
exit and point pruning are off; ALMP uses the dense masked form, its mask built in the graph from
``lines_junc_idx``; :func:`export_filter_matches` avoids reductions over empty axes, so zero lines work.
Thresholds are fixed at export (metadata ``filter_threshold``, ``line_filter_threshold``, with
``lightgluestick_format``, ``features``, ``input_dim``, ``descriptor_dim``, ``n_layers``, ``precision``,
``weights``, ``opset``, ``version``); :class:`OnnxMatcher` refilters lines for another threshold and
answers an image with no node itself. Exporter: TorchScript (``torch.onnx.export(..., dynamo=False)``).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ..weights import FEATURE_DIMS
from .layers import filter_matches, normalize_keypoints, sigmoid_log_double_softmax
from .validate import check_descriptor_dim

__all__ = [
    "ONNX_OPSET", "INPUT_NAMES", "OUTPUT_NAMES", "FEATURE_DESCRIPTOR_DIMS", "ExportableMatcher",
    "export_filter_matches", "export_onnx", "read_metadata", "require_onnxruntime", "OnnxMatcher",
    "default_cache_path", "cached_export", "add_arguments", "run",
]

#: ONNX opset of the export (``scaled_dot_product_attention`` and LayerNorm as single ops need >= 17).
ONNX_OPSET = 17
INPUT_NAMES = ("keypoints0", "keypoints1", "descriptors0", "descriptors1",
               "lines_junc_idx0", "lines_junc_idx1", "image_size0", "image_size1")
OUTPUT_NAMES = ("log_assignment", "line_log_assignment", "matches0", "matches1", "matching_scores0",
                "matching_scores1", "line_matches0", "line_matches1", "line_matching_scores0",
                "line_matching_scores1")
#: descriptor size of each feature type (:data:`lightgluestick.weights.FEATURE_DIMS`)
FEATURE_DESCRIPTOR_DIMS = FEATURE_DIMS
#: the value of metadata ``lightgluestick_format`` in our files
FORMAT = "matcher"
INSTALL_HINT = 'pip install ".[onnx]"  (or: pip install onnx onnxruntime)'
#: why ``precision="fp16"`` / ``"bf16"`` exports are refused (the behaviour of torch 2.13 and onnxruntime 1.32)
REDUCED_PRECISION_MESSAGE = (
    "ONNX export in fp16/bf16 is not available yet: the TorchScript exporter writes LayerNormalization nodes "
    "with mixed fp16/fp32 types, which onnxruntime refuses to load; export in fp32")
_DTYPES = {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}
#: the precisions ``export onnx`` writes (:data:`REDUCED_PRECISION_MESSAGE` for the others)
EXPORT_PRECISIONS = ("fp32",)


# ---------------------------------------------------------------------------------------------
# the exported computation
# ---------------------------------------------------------------------------------------------


def export_filter_matches(scores: torch.Tensor, th: float) -> tuple[torch.Tensor, ...]:
    """:func:`~lightgluestick.matching.layers.filter_matches` (no masks) of ``scores`` ``[B, M + 1, N + 1]``
    (dustbins last), threshold ``th``, without a reduction over an empty axis (``M`` or ``N`` may be 0):
    the dustbins are set to ``-inf`` and kept, so both argmaxes run over ``N + 1`` / ``M + 1`` entries and
    a row whose best entry is the dustbin has no match. Returns ``matches0`` ``[B, M]`` int64 (-1 =
    none), ``matches1`` ``[B, N]``, ``mscores0`` ``[B, M]``, ``mscores1`` ``[B, N]``."""
    m1p, n1p = scores.shape[1], scores.shape[2]  # M + 1, N + 1
    rows = torch.arange(m1p, device=scores.device)
    cols = torch.arange(n1p, device=scores.device)
    inner = (rows[:, None] < m1p - 1) & (cols[None, :] < n1p - 1)
    s = torch.where(inner[None], scores, torch.full_like(scores, float("-inf")))
    max0, max1 = s.max(2), s.max(1)  # [B, M + 1] over columns, [B, N + 1] over rows
    a0, a1 = max0.indices, max1.indices
    ok0 = (a0 < n1p - 1) & (rows[None] < m1p - 1)
    ok1 = (a1 < m1p - 1) & (cols[None] < n1p - 1)
    mutual0 = ok0 & (rows[None] == a1.gather(1, a0))
    mutual1 = ok1 & (cols[None] == a0.gather(1, a1))
    zero = torch.zeros_like(max0.values)
    ms0 = torch.where(mutual0, max0.values.exp(), zero)
    ms1 = torch.where(mutual1, ms0.gather(1, a1), torch.zeros_like(max1.values))
    valid0 = mutual0 & (ms0 > th)
    valid1 = mutual1 & valid0.gather(1, a1)
    m0 = torch.where(valid0, a0, torch.full_like(a0, -1))
    m1 = torch.where(valid1, a1, torch.full_like(a1, -1))
    return m0[:, :-1], m1[:, :-1], ms0[:, :-1], ms1[:, :-1]


def _line_threshold(conf: Any) -> float:
    """The line matches' threshold of a matcher config: ``line_filter_threshold``, else ``filter_threshold``."""
    th = getattr(conf, "line_filter_threshold", None)
    return float(conf.filter_threshold if th is None else th)


class ExportableMatcher(nn.Module):
    """``matcher`` (a LightGlueStick) at a fixed depth with the graph's flat tensor signature. Shares its
    parameters and precision (:meth:`LightGlueStick.set_precision`: layers in it, normalisation and heads
    in fp32). ``layers``: layers to run (1..n_layers; None: all), the last one's head gives the output, as
    an early exit after that layer would."""

    def __init__(self, matcher: nn.Module, layers: int | None = None) -> None:
        super().__init__()
        n = int(matcher.conf.n_layers)
        if layers is None:
            layers = n
        if isinstance(layers, bool) or not isinstance(layers, int) or not 1 <= layers <= n:
            raise ValueError(f"layers must be an int in [1, {n}], got {layers!r}")
        self.matcher = matcher
        self.layers = layers
        self.filter_threshold = float(matcher.conf.filter_threshold)
        self.line_filter_threshold = _line_threshold(matcher.conf)

    def _almp(self, block: nn.Module, x: torch.Tensor, enc: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """ALMP on the junction rows ``[0, J)``, ``J = max(idx) + 1`` (0 without lines), dense mask.

        Runs on ``max(J, 1)`` rows: without lines, row 0 attends to itself alone and its update is
        dropped, so no tensor of the graph is empty (onnxruntime cannot reshape an empty tensor
        with an inferred dimension)."""
        J = torch.cat([idx.reshape(-1), idx.new_full((1,), -1)]).max() + 1
        Jp = torch.clamp(J, min=1)  # N >= 1 here (OnnxMatcher answers images without nodes itself)
        rows = torch.arange(Jp, device=x.device)
        a, b = idx[0, :, 0], idx[0, :, 1]
        oa = (rows[:, None] == a[None, :]).to(torch.float32)  # [J, L] one-hot endpoints
        ob = (rows[:, None] == b[None, :]).to(torch.float32)
        adj = (oa @ ob.transpose(0, 1) + ob @ oa.transpose(0, 1)) > 0
        mask = (adj | (rows[:, None] == rows[None, :]))[None, None]  # self included, [1, 1, J, J]
        xj = x.index_select(1, rows)
        q, k, v = block.qkv(xj, enc.index_select(-2, rows))
        yj = block.update(xj, F.scaled_dot_product_attention(q, k, v, attn_mask=mask))
        yj = torch.where((rows < J)[None, :, None], yj, xj)
        rest = x.index_select(1, torch.arange(Jp, x.shape[1], device=x.device))
        return torch.cat([yj, rest], 1)

    @staticmethod
    def _line_head(head: nn.Module, desc0: torch.Tensor, desc1: torch.Tensor, idx0: torch.Tensor,
                   idx1: torch.Tensor) -> torch.Tensor:
        """:meth:`MatchAssignment.line_assignment` (the same products, one per endpoint pairing) without
        its ``[B, L0, 2, L1, 2]`` reshape: ONNX Reshape reads a 0 in the target shape as "keep this
        dimension", which breaks for an image without lines."""
        D = desc0.shape[-1]

        def ends(desc, idx):  # [1, L, D] rows of the first and the second endpoints
            return desc.index_select(1, idx[0, :, 0]), desc.index_select(1, idx[0, :, 1])

        (a0, b0), (a1, b1) = ends(desc0, idx0), ends(desc1, idx1)
        pa0, pb0, pa1, pb1 = (head.final_proj_line(t) for t in (a0, b0, a1, b1))

        def sim(x, y):
            return torch.einsum("bnd,bmd->bnm", x, y) / D**0.5

        raw = 0.5 * torch.maximum(sim(pa0, pa1) + sim(pb0, pb1), sim(pa0, pb1) + sim(pb0, pa1))
        z0 = (head.endp_matchability(a0) + head.endp_matchability(b0)) / 2
        z1 = (head.endp_matchability(a1) + head.endp_matchability(b1)) / 2
        return sigmoid_log_double_softmax(raw, z0, z1)

    def forward(self, keypoints0, keypoints1, descriptors0, descriptors1, lines_junc_idx0, lines_junc_idx1,
                image_size0, image_size1):
        """Shapes in the module docstring; returns the outputs in the order of :data:`OUTPUT_NAMES`."""
        mt = self.matcher
        base = mt.posenc.Wr.weight.dtype
        compute = _DTYPES.get(getattr(mt, "precision", "fp32"), base)
        enc0 = mt.posenc(normalize_keypoints(keypoints0.to(base), image_size0.to(base)))
        enc1 = mt.posenc(normalize_keypoints(keypoints1.to(base), image_size1.to(base)))
        enc0, enc1 = enc0.to(compute), enc1.to(compute)
        desc0 = mt.input_proj(descriptors0.to(compute))
        desc1 = mt.input_proj(descriptors1.to(compute))
        for i in range(self.layers):  # a fixed depth: unrolled in the graph
            layer = mt.transformers[i]
            desc0 = layer.self_attn(desc0, enc0)
            desc1 = layer.self_attn(desc1, enc1)
            desc0 = self._almp(layer.line_layer, desc0, enc0, lines_junc_idx0)
            desc1 = self._almp(layer.line_layer, desc1, enc1, lines_junc_idx1)
            desc0, desc1 = layer.cross_attn(desc0, desc1)
        head = mt.log_assignment[self.layers - 1]
        desc0, desc1 = desc0.to(base), desc1.to(base)
        la = head(desc0, desc1)
        lla = self._line_head(head, desc0, desc1, lines_junc_idx0, lines_junc_idx1)
        m0, m1, ms0, ms1 = export_filter_matches(la, self.filter_threshold)
        lm0, lm1, lms0, lms1 = export_filter_matches(lla, self.line_filter_threshold)
        return la, lla, m0, m1, ms0, ms1, lm0, lm1, lms0, lms1


def _log_sigmoid_symbolic(g, x):
    """``aten::log_sigmoid`` as ``min(x, 0) - log(1 + exp(-|x|))``.

    The TorchScript exporter's own symbolic is ``Log(Sigmoid(x))``, which loses the value where
    ``sigmoid(x)`` is subnormal and gives ``-inf`` below about -104 (fp32): on the demo pair that moved
    log-assignment entries near -140 by up to 1.7. This form is exact to fp32 rounding everywhere."""
    zero = g.op("Constant", value_t=torch.tensor(0.0, dtype=torch.float32))
    one = g.op("Constant", value_t=torch.tensor(1.0, dtype=torch.float32))
    tail = g.op("Log", g.op("Add", one, g.op("Exp", g.op("Neg", g.op("Abs", x)))))
    return g.op("Sub", g.op("Min", x, zero), tail)


def _example_inputs(input_dim: int, n: int = 48, lines: int = 12) -> tuple[torch.Tensor, ...]:
    """Tracing inputs: ``n`` nodes, ``lines`` lines over the first junctions (values do not matter)."""
    g = torch.Generator().manual_seed(0)
    kp = torch.rand(1, n, 2, generator=g) * 500
    desc = torch.nn.functional.normalize(torch.randn(1, n, input_dim, generator=g), dim=-1)
    idx = torch.stack([torch.arange(lines), (torch.arange(lines) + 1) % (lines + 3)], -1)[None]
    size = torch.tensor([[640.0, 480.0]])
    return kp, kp.flip(1).contiguous(), desc, desc.flip(1).contiguous(), idx, idx.clone(), size, size.clone()


def export_onnx(
    matcher: nn.Module,
    path: str | os.PathLike,
    *,
    features: str = "aliked",
    layers: int | None = None,
    precision: str = "fp32",
    weights: str = "",
    opset: int = ONNX_OPSET,
    cache_key: str = "",
) -> Path:
    """Export ``matcher`` (a LightGlueStick, not modified; its early-exit and pruning settings are ignored)
    to the ``.onnx`` file ``path`` (replaced atomically) and return it; signature and metadata in the module
    docstring.

    Args:
        features: the feature type the matcher is for (recorded; checked against the descriptor size).
        layers: layers to run (None: all ``n_layers``).
        precision: ``"fp32"``; ``"fp16"`` / ``"bf16"`` are refused (:data:`REDUCED_PRECISION_MESSAGE`).
        weights: a description of the weights (recorded).
        opset: ONNX opset (>= 17).
        cache_key: the key of :func:`cached_export`'s slot (recorded as ``cache_key`` when given).
    """
    import copy

    try:
        import onnx
    except ImportError as exc:
        raise ImportError(f"ONNX export needs the 'onnx' package: {INSTALL_HINT}") from exc
    if not hasattr(matcher, "transformers") or not hasattr(matcher, "conf"):
        raise TypeError(f"export_onnx takes a LightGlueStick, got {type(matcher).__name__}")
    if features not in FEATURE_DESCRIPTOR_DIMS:
        raise ValueError(f"unknown features {features!r}; choose one of {sorted(FEATURE_DESCRIPTOR_DIMS)}")
    input_dim = int(matcher.conf.input_dim)
    check_descriptor_dim(input_dim, FEATURE_DESCRIPTOR_DIMS[features], "the matcher's weights", f"features={features!r}")
    if precision not in ("fp32", "fp16", "bf16"):
        raise ValueError(f"precision must be 'fp32', 'fp16' or 'bf16', got {precision!r}")
    if precision != "fp32":
        raise ValueError(REDUCED_PRECISION_MESSAGE)
    if isinstance(opset, bool) or not isinstance(opset, int) or opset < ONNX_OPSET:
        raise ValueError(f"opset must be an int >= {ONNX_OPSET}, got {opset!r}")
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"ONNX output '{path}' is a folder, not a file")
    if not path.resolve().parent.is_dir():
        raise FileNotFoundError(f"folder of the ONNX output does not exist: '{path.resolve().parent}'")
    model = copy.deepcopy(matcher).cpu().float().eval()
    wrapper = ExportableMatcher(model, layers).eval()
    dyn = {"log_assignment": {1: "N0p1", 2: "N1p1"}, "line_log_assignment": {1: "L0p1", 2: "L1p1"}}
    for i in (0, 1):
        for key, axis in (("keypoints", "N"), ("descriptors", "N"), ("lines_junc_idx", "L"), ("matches", "N"),
                          ("matching_scores", "N"), ("line_matches", "L"), ("line_matching_scores", "L")):
            dyn[f"{key}{i}"] = {1: f"{axis}{i}"}
    fd, tmp = tempfile.mkstemp(suffix=".onnx.tmp", dir=str(path.resolve().parent))
    os.close(fd)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation and tracer notes
            torch.onnx.register_custom_op_symbolic("aten::log_sigmoid", _log_sigmoid_symbolic, opset)
            try:
                torch.onnx.export(wrapper, _example_inputs(input_dim), tmp, dynamo=False, opset_version=opset,
                                  input_names=list(INPUT_NAMES), output_names=list(OUTPUT_NAMES),
                                  dynamic_axes=dyn, do_constant_folding=True)
            finally:
                torch.onnx.unregister_custom_op_symbolic("aten::log_sigmoid", opset)
        proto = onnx.load(tmp)
        from .. import __version__

        meta = {"lightgluestick_format": FORMAT, "features": features, "input_dim": str(input_dim),
                "descriptor_dim": str(int(model.conf.descriptor_dim)), "n_layers": str(wrapper.layers),
                "precision": precision, "filter_threshold": repr(wrapper.filter_threshold),
                "line_filter_threshold": repr(wrapper.line_filter_threshold),
                "weights": str(weights), "opset": str(opset), "version": str(__version__)}
        if cache_key:
            meta["cache_key"] = str(cache_key)
        del proto.metadata_props[:]
        for k, v in meta.items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = k, v
        onnx.checker.check_model(proto)
        onnx.save(proto, tmp)
        from ..durable import replace_durably, umask_mode

        os.chmod(tmp, umask_mode())  # mkstemp's 0600: the umask decides, as for every other output
        replace_durably(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


# ---------------------------------------------------------------------------------------------
# running it
# ---------------------------------------------------------------------------------------------


def require_onnxruntime():
    """The ``onnxruntime`` module, or an ImportError that names the extra to install."""
    try:
        import onnxruntime
    except ImportError as exc:
        raise ImportError(f"the onnxruntime backend needs the 'onnxruntime' package: {INSTALL_HINT}") from exc
    return onnxruntime


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The ``metadata_props`` of an ONNX file written by :func:`export_onnx` (ValueError otherwise)."""
    ort = require_onnxruntime()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ONNX file not found: '{path}'")
    try:
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for unreadable files
        raise ValueError(f"'{path}' is not a readable ONNX model: {str(exc).splitlines()[0]}") from None
    return _checked_metadata(sess, path)


def _checked_metadata(sess, path: Path) -> dict[str, str]:
    meta = dict(sess.get_modelmeta().custom_metadata_map)
    if meta.get("lightgluestick_format") != FORMAT:
        raise ValueError(f"'{path}' is not a LightGlueStick matcher exported by 'lightgluestick export onnx' "
                         "(no lightgluestick_format metadata)")
    names = [i.name for i in sess.get_inputs()]
    if tuple(names) != INPUT_NAMES:
        raise ValueError(f"'{path}' has inputs {names}, expected {list(INPUT_NAMES)}")
    return meta


class OnnxMatcher:
    """The matcher through onnxruntime, called like the PyTorch :class:`LightGlueStick`.

    ``OnnxMatcher(path)(data)`` takes the input dictionary of one unpadded pair (batch size 1; optional
    ``view{i}["image_size"]``, else the keypoint extent ``1 + max - min`` as in PyTorch) and returns the
    PyTorch matcher's keys (``early_exit_layer_idx`` = the fixed depth) on ``device``.

    Args:
        path: a file from :func:`export_onnx`.
        features, input_dim: when given, the features the file must be for and the descriptor size the
            caller feeds (else ValueError).
        threads: ``intra_op_num_threads`` (None: ``torch.get_num_threads()``, so both backends use the same).
        providers: onnxruntime execution providers (None: CUDA first when ``device`` is CUDA and
            available, then the CPU).
        device: where the outputs go (the inputs are copied to the host for onnxruntime).
        line_filter_threshold: the line matches' threshold, in [0, 1) (None: the one fixed in the graph,
            metadata ``line_filter_threshold``; a file without it: its ``filter_threshold``). Another
            value filters the line matches again from ``line_log_assignment``, as the PyTorch matcher does.
    """

    def __init__(self, path: str | os.PathLike, *, features: str | None = None,
                 input_dim: int | None = None, threads: int | None = None,
                 providers: Sequence[str] | None = None, device: str | torch.device = "cpu",
                 line_filter_threshold: float | None = None) -> None:
        if line_filter_threshold is not None:
            if isinstance(line_filter_threshold, bool) or not isinstance(line_filter_threshold, (int, float)):
                raise TypeError(f"line_filter_threshold must be a number, got {type(line_filter_threshold).__name__}")
            if not 0 <= line_filter_threshold < 1:
                raise ValueError(f"line_filter_threshold must be in [0, 1), got {line_filter_threshold!r}")
        ort = require_onnxruntime()
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"ONNX file not found: '{self.path}'")
        opts = ort.SessionOptions()
        n = torch.get_num_threads() if threads is None else threads
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"threads must be a positive int, got {threads!r}")
        opts.intra_op_num_threads = n
        opts.inter_op_num_threads = 1
        self.device = torch.device(device)
        if providers is None:
            providers = ["CPUExecutionProvider"]
            if self.device.type == "cuda" and "CUDAExecutionProvider" in ort.get_available_providers():
                providers = ["CUDAExecutionProvider"] + providers
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=opts, providers=list(providers))
        except Exception as exc:
            raise ValueError(f"'{self.path}' is not a loadable ONNX model: {str(exc).splitlines()[0]}") from None
        self.metadata = _checked_metadata(self.session, self.path)
        self.features = self.metadata.get("features")
        self.input_dim = int(self.metadata["input_dim"])
        self.n_layers = int(self.metadata["n_layers"])
        self.precision = self.metadata.get("precision", "fp32")
        self.filter_threshold = float(self.metadata["filter_threshold"])
        #: the line threshold fixed in the graph
        self.graph_line_filter_threshold = float(self.metadata.get("line_filter_threshold", self.filter_threshold))
        self.line_filter_threshold = (self.graph_line_filter_threshold if line_filter_threshold is None
                                      else float(line_filter_threshold))
        if features is not None and features != self.features:
            raise ValueError(f"ONNX file '{self.path}' was exported for features={self.features!r}, "
                             f"not {features!r}: export one with 'lightgluestick export onnx OUT --features {features}'")
        check_descriptor_dim(self.input_dim, input_dim, f"ONNX file '{self.path}'")

    def __repr__(self) -> str:
        return (f"OnnxMatcher('{self.path}', features={self.features!r}, input_dim={self.input_dim}, "
                f"n_layers={self.n_layers}, precision={self.precision!r})")

    def feeds(self, data: Mapping[str, Any]) -> dict[str, Any]:
        """The onnxruntime feed (numpy arrays) for an input dictionary of one pair (validated)."""
        import numpy as np

        from .validate import validate_inputs

        validate_inputs(data, self.input_dim)
        if data["keypoints0"].shape[0] != 1:
            raise ValueError(f"the onnxruntime matcher takes one pair (batch size 1), got {data['keypoints0'].shape[0]}")
        for i in (0, 1):
            for key in (f"keypoint_mask{i}", f"line_mask{i}"):
                mask = data.get(key)
                if mask is not None and not bool(torch.as_tensor(mask).all()):
                    raise ValueError(f"the onnxruntime matcher takes unpadded pairs: {key!r} masks entries")
        feed: dict[str, Any] = {}
        for i in (0, 1):
            kp = data[f"keypoints{i}"].detach().float().cpu()
            feed[f"keypoints{i}"] = np.ascontiguousarray(kp.numpy())
            feed[f"descriptors{i}"] = np.ascontiguousarray(data[f"descriptors{i}"].detach().float().cpu().numpy())
            idx = data.get(f"lines_junc_idx{i}")
            idx = torch.zeros((1, 0, 2), dtype=torch.long) if idx is None else idx.detach().long().cpu()
            feed[f"lines_junc_idx{i}"] = np.ascontiguousarray(idx.numpy())
            view = data.get(f"view{i}") or {}
            size = view.get("image_size")
            if size is None:  # the PyTorch model's fallback: the keypoint extent
                size = 1 + kp[0].amax(0) - kp[0].amin(0)
            feed[f"image_size{i}"] = np.ascontiguousarray(
                torch.as_tensor(size).detach().float().cpu().reshape(1, 2).numpy())
        return feed

    def __call__(self, data: Mapping[str, Any]) -> dict[str, Any]:
        feed = self.feeds(data)
        m, n = feed["keypoints0"].shape[1], feed["keypoints1"].shape[1]
        L0, L1 = feed["lines_junc_idx0"].shape[1], feed["lines_junc_idx1"].shape[1]
        dev = self.device
        if m == 0 or n == 0:  # no node: the PyTorch model's early return (nothing to attend to)
            from .lightgluestick import no_node_output

            return no_node_output(1, m, n, L0, L1, torch.float32, dev)
        values = self.session.run(list(OUTPUT_NAMES), feed)
        out: dict[str, Any] = {k: torch.from_numpy(v) for k, v in zip(OUTPUT_NAMES, values, strict=True)}
        if self.line_filter_threshold != self.graph_line_filter_threshold:
            lm = filter_matches(out["line_log_assignment"], self.line_filter_threshold)
            keys = ("line_matches0", "line_matches1", "line_matching_scores0", "line_matching_scores1")
            out.update(zip(keys, lm, strict=True))
        out = {k: v.to(dev) for k, v in out.items()}
        out["prune0"] = torch.full((1, m), float(self.n_layers), device=dev)
        out["prune1"] = torch.full((1, n), float(self.n_layers), device=dev)
        out["early_exit_layer_idx"] = self.n_layers
        out["early_exit_layers"] = torch.full((1,), self.n_layers, dtype=torch.long, device=dev)
        return out


# ---------------------------------------------------------------------------------------------
# a cached export (Pipeline(backend="onnxruntime") without a path)
# ---------------------------------------------------------------------------------------------


def _cache_dir() -> Path:
    """``$LIGHTGLUESTICK_CACHE/onnx``, else ``$XDG_CACHE_HOME/lightgluestick/onnx`` (``~/.cache``)."""
    root = os.environ.get("LIGHTGLUESTICK_CACHE")
    if root:
        return Path(root) / "onnx"
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(xdg) / "lightgluestick" / "onnx"


def _cache_key(matcher: nn.Module, features: str, layers: int | None, precision: str) -> str:
    """The export's key: a SHA-256 (16 hex digits) of the weights, the config, the export options and the
    package, torch and opset versions."""
    from .. import __version__

    h = hashlib.sha256()
    for k, v in sorted(matcher.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().float().cpu().contiguous().numpy().tobytes())
    h.update(repr((sorted(matcher.conf.to_dict().items()), features, layers, precision, ONNX_OPSET,
                   __version__, torch.__version__)).encode())
    return h.hexdigest()[:16]


def default_cache_path(matcher: nn.Module, features: str, layers: int | None = None,
                       precision: str = "fp32") -> Path:
    """Where :func:`cached_export` keeps the export of ``matcher``: named by a SHA-256 of its weights,
    its config, the export options and the package and torch versions (a change of any makes a new file)."""
    return _cache_dir() / f"matcher-{features}-{_cache_key(matcher, features, layers, precision)}.onnx"


def _cache_mismatch(path: Path, expected: Mapping[str, str]) -> str | None:
    """Why the file in a cache slot is not the export ``expected`` (its metadata), or None when it is."""
    try:
        meta = read_metadata(path)
    except (ValueError, FileNotFoundError) as exc:
        return f"it cannot be used ({str(exc).splitlines()[0]})"
    for k, v in expected.items():
        if meta.get(k) != v:
            return f"it was exported with {k} {meta.get(k)!r}, this configuration needs {v!r}"
    return None


def cached_export(matcher: nn.Module, features: str, layers: int | None = None, precision: str = "fp32",
                  weights: str = "") -> Path:
    """The ONNX file of ``matcher`` in the cache (:func:`default_cache_path`), exported on first use.

    A file found in the slot must carry the same ``cache_key``, features, descriptor size, depth and
    thresholds; one that does not (another configuration, a truncated or corrupt file) is exported again
    with a warning naming it; one the export cannot replace is a ValueError naming it."""
    key = _cache_key(matcher, features, layers, precision)
    path = _cache_dir() / f"matcher-{features}-{key}.onnx"
    n_layers = int(matcher.conf.n_layers) if layers is None else int(layers)
    expected = {"cache_key": key, "features": features, "input_dim": str(int(matcher.conf.input_dim)),
                "n_layers": str(n_layers), "precision": precision,
                "filter_threshold": repr(float(matcher.conf.filter_threshold)),
                "line_filter_threshold": repr(_line_threshold(matcher.conf))}
    if path.exists():
        why = _cache_mismatch(path, expected) if path.is_file() else "it is not a file"
        if why is None:
            return path
        if not path.is_file():
            raise ValueError(f"the ONNX cache slot '{path}' is not a file: remove it")
        warnings.warn(f"the cached ONNX file '{path}' is not this matcher's export ({why}): exporting it again",
                      stacklevel=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    export_onnx(matcher, path, features=features, layers=layers, precision=precision, weights=weights,
                cache_key=key)
    why = _cache_mismatch(path, expected)
    if why is not None:
        raise ValueError(f"the ONNX export '{path}' does not match the matcher ({why})")
    return path


# ---------------------------------------------------------------------------------------------
# command line: lightgluestick export onnx OUT.onnx
# ---------------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``lightgluestick export onnx``."""
    from ..argtypes import count_arg
    from ..options import add_features, add_weights

    p.add_argument("output", metavar="OUT.onnx", help="the ONNX file to write")
    add_features(p)
    add_weights(p)
    p.add_argument("--layers", type=count_arg("--layers", 1), default=None,
                   help="layers to run (default: all). The graph runs this fixed depth: early exit and "
                        "point pruning are off in the ONNX model")
    p.add_argument("--precision", default="fp32", choices=list(EXPORT_PRECISIONS),
                   help="precision of the graph (fp16/bf16 exports are not offered: the exporter writes "
                        "mixed-type LayerNormalization nodes that onnxruntime rejects)")
    p.add_argument("--filter-threshold", type=float, default=None,
                   help="match threshold fixed in the graph (default: the checkpoint's)")
    p.add_argument("--line-filter-threshold", type=float, default=None,
                   help="line match threshold fixed in the graph (default: the checkpoint's, else --filter-threshold)")


def run(args: argparse.Namespace) -> int:
    """Body of ``lightgluestick export onnx``: load the matcher, export, print one line."""
    from ..weights import matcher_weights
    from .lightgluestick import LightGlueStick

    if args.precision != "fp32":  # before loading anything
        raise ValueError(REDUCED_PRECISION_MESSAGE)
    weights = matcher_weights(args.weights, args.features)
    opts = {}
    for name, value in (("filter_threshold", args.filter_threshold), ("line_filter_threshold", args.line_filter_threshold)):
        if value is not None:
            if not 0 <= value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be in [0, 1), got {value}")
            opts[name] = value
    matcher = LightGlueStick(weights=weights, input_dim=FEATURE_DESCRIPTOR_DIMS[args.features], **opts).eval()
    n = int(matcher.conf.n_layers)
    if args.layers is not None and args.layers > n:
        raise ValueError(f"--layers {args.layers}: the matcher has {n} layers")
    out = Path(args.output)
    if out.suffix.lower() != ".onnx":
        raise ValueError(f"the output file should end in .onnx, got '{out}'")
    export_onnx(matcher, out, features=args.features, layers=args.layers, precision=args.precision,
                weights=str(weights))
    size = out.stat().st_size / 2**20
    print(f"wrote {out} ({size:.1f} MiB; features={args.features}, {args.layers or n} layers, {args.precision}, "
          "fixed depth: no early exit, no pruning)")
    return 0
