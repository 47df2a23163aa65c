"""``lightgluestick match-pairs``: match the pairs of an image collection from ``features.h5``, in batches.

>>> from lightgluestick.collection import match_pairs
>>> report = match_pairs("features.h5", "pairs.txt", "matches.h5")   # or "exhaustive", "sequential:5"

The layout of ``matches.h5`` (one group per pair named by hloc's ``names_to_pair``; ``matches0``,
``matching_scores0``, ``line_matches0``, ``line_matching_scores0``; fingerprints of the features matched)
is documented in docs/collections.md. The matcher reads ``matcher_keypoints`` / ``matcher_image_size``,
what :meth:`Pipeline.match` feeds it, so the matches equal its own; pairs are matched ``B`` at a time,
padded with masks (:func:`~lightgluestick.matching.lightgluestick.pad_batch`), capped on the CPU at
``CPU_BATCH_NODES`` padded nodes per call; point pruning is off. Resumable and crash-safe
(:mod:`lightgluestick.collection.store`), one writer per output; inputs are checked first (:mod:`.checks`).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..durable import same_file
from .checks import keypoints_fingerprint, read_image_group
from .distributed import DEFAULT_TIMEOUT_S, RankGroup, RankInfo, rank_device, rank_from_env, shard, threads_per_rank, wants_cuda
from .extract import FEATURES_FORMAT
from .names import describe_names, names_to_pair, pairs_from_spec, unique_pairs
from .store import Entry, H5Store, first_line, iter_entries, parts_dir

PathLike = str | os.PathLike

MATCHES_FORMAT = "lightgluestick-matches-v1"


@dataclass
class MatchReport:
    """What :func:`match_pairs` did: ``matched`` pairs (in this run), ``already`` (in the file before),
    ``redone`` (in the file before, matched on other features: matched again, among ``matched``), ``skipped`` ``[(name0, name1, failed image, reason)]`` (an image extract could not read), ``path``,
    ``seconds`` (matching only; the slowest rank's in a sharded run), ``rank`` / ``world_size`` (0 / 1
    unless sharded)."""

    path: Path
    matched: list[tuple[str, str]] = field(default_factory=list)
    already: list[tuple[str, str]] = field(default_factory=list)
    skipped: list[tuple[str, str, str, str]] = field(default_factory=list)
    redone: list[tuple[str, str]] = field(default_factory=list)
    seconds: float = 0.0
    rank: int = 0
    world_size: int = 1


class FeaturesFile:
    """A ``features.h5`` written by ``extract``, opened read-only.

    Attributes:
        path; ``config`` (the parsed ``config`` attribute); ``entries`` ``{name: error or None}``.
    """

    def __init__(self, path: PathLike) -> None:
        import h5py

        self.path = Path(path)
        if not self.path.is_file():
            hint = ""
            if parts_dir(self.path).is_dir():
                hint = f" ('{parts_dir(self.path)}' exists: an interrupted extract; run it again to finish the file)"
            raise ValueError(f"features file not found: '{self.path}'{hint}" if not self.path.exists()
                             else f"features '{self.path}' is not a file")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as exc:
            raise ValueError(f"features file '{self.path}' cannot be read by HDF5 ({first_line(exc)})") from None
        fmt = self._f.attrs.get("format")
        if fmt != FEATURES_FORMAT or "config" not in self._f.attrs:
            self._f.close()
            raise ValueError(f"'{self.path}' is not a features file of 'lightgluestick extract' "
                             f"(format {fmt!r}, expected {FEATURES_FORMAT!r})")
        try:
            self.config: dict[str, Any] = json.loads(self._f.attrs["config"])
            dim = self.config["descriptor_dim"]
            front = self.config["frontend"]
            if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1 or not isinstance(front, dict):
                raise ValueError("descriptor_dim or frontend of the wrong type")
        except (TypeError, ValueError, KeyError) as exc:
            self._f.close()
            raise ValueError(f"'{self.path}': the file attribute 'config' is not the configuration of "
                             f"'lightgluestick extract' ({first_line(exc)})") from None
        self.entries: dict[str, str | None] = dict(iter_entries(self._f, "keypoints"))
        self.interrupted = parts_dir(self.path).is_dir()
        self._fingerprints: dict[str, str] = {}

    @property
    def descriptor_dim(self) -> int:
        return int(self.config["descriptor_dim"])

    @property
    def official(self) -> bool:
        return bool(self.config["frontend"].get("official", False))

    def fingerprint(self, name: str) -> str:
        """The fingerprint of image ``name`` (:func:`~.checks.keypoints_fingerprint` of its ``keypoints``)."""
        if name not in self._fingerprints:
            arrays, _ = read_image_group(self._f, name, ("keypoints",), file=self.path)
            self._fingerprints[name] = keypoints_fingerprint(arrays["keypoints"])
        return self._fingerprints[name]

    def checked(self, name: str, with_image_size: bool = True) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The datasets and attributes :meth:`view` reads of image ``name``, each present and checked
        (:func:`~.checks.read_image_group`): a ValueError names the file, the group and the key."""
        return read_image_group(
            self._f, name, ("keypoints", "matcher_keypoints", "descriptors", "scores", "lines_junc_idx",
                            "line_scores"),
            ("num_junctions",) + (("matcher_image_size",) if with_image_size else ()),
            file=self.path, descriptor_dim=self.descriptor_dim)

    def view(self, name: str, device: torch.device, with_image_size: bool = True) -> dict[str, Any]:
        """Matcher inputs of one image (batch size 1, keys without the view index): ``keypoints`` [1, N, 2]
        (``matcher_keypoints``), ``keypoint_scores`` [1, N], ``descriptors`` [1, N, D], ``lines`` [1, L, 2, 2]
        (the nodes at ``lines_junc_idx``), ``lines_junc_idx`` [1, L, 2] int64, ``line_scores`` [1, L],
        ``view`` = ``{"image_size": [1, 2]}`` (W, H of the processed image; empty when not ``with_image_size``).

        Every dataset and attribute read is checked (:func:`~.checks.read_image_group`): a ValueError names
        the file, the group and the key."""
        arrays, attrs = self.checked(name, with_image_size)
        kp = torch.from_numpy(arrays["matcher_keypoints"].astype(np.float32)).to(device)
        desc = torch.from_numpy(np.ascontiguousarray(arrays["descriptors"].T.astype(np.float32))).to(device)
        jidx = torch.from_numpy(arrays["lines_junc_idx"].astype(np.int64)).to(device)
        out: dict[str, Any] = {
            "keypoints": kp[None],
            "keypoint_scores": torch.from_numpy(arrays["scores"].astype(np.float32)).to(device)[None],
            "descriptors": desc[None],
            "lines": kp[jidx].reshape(-1, 2, 2)[None],
            "lines_junc_idx": jidx[None],
            "line_scores": torch.from_numpy(arrays["line_scores"].astype(np.float32)).to(device)[None],
            "view": {},
        }
        if with_image_size:
            w, h = (float(v) for v in attrs["matcher_image_size"])
            out["view"] = {"image_size": torch.tensor([[w, h]], device=device)}
        return out

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> FeaturesFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def pair_item(v0: Mapping[str, Any], v1: Mapping[str, Any]) -> dict[str, Any]:
    """The matcher input of one pair from two :meth:`FeaturesFile.view` dictionaries."""
    item = {f"{k}0": v for k, v in v0.items()}
    item.update({f"{k}1": v for k, v in v1.items()})
    return item


#: ``match_pairs``' default cap on the padded nodes of one matcher call on the CPU (``batch_nodes``): a call of
#: ``b`` pairs padded to ``n`` nodes per image holds at most ``b * n <= CPU_BATCH_NODES``. Larger calls run
#: slower per pair on the CPU, not faster: the matcher is compute-bound there (SDPA and the linear layers at
#: 1k+ nodes are near the cores' peak already), and a batch's intermediate tensors outgrow the caches that a
#: single pair's fit in; batches of small graphs stay under the cap and are still batched
#: (``python -m lightgluestick_lab.bench pairs`` times both, docs/results.md "Image collections").
CPU_BATCH_NODES = 2048


def batch_groups(items: Sequence[Mapping[str, Any]], max_nodes: int | None) -> list[list[int]]:
    """Split ``items`` (in order) into consecutive groups of at least one pair whose padded size, the group's
    length times its largest node count in either image, stays within ``max_nodes`` (None or 0: one group)."""
    if not items:
        return []
    if not max_nodes:
        return [list(range(len(items)))]
    groups: list[list[int]] = [[]]
    widest = 0
    for i, it in enumerate(items):
        n = max(int(it["keypoints0"].shape[-2]), int(it["keypoints1"].shape[-2]))
        g = groups[-1]
        if g and (len(g) + 1) * max(widest, n) > max_nodes:
            groups.append([])
            g, widest = groups[-1], 0
        g.append(i)
        widest = max(widest, n)
    return groups


def match_items(matcher: torch.nn.Module, items: Sequence[Mapping[str, Any]],
                max_nodes: int | None = None, workers: int = 1) -> list[dict[str, np.ndarray]]:
    """Match pairs (matcher inputs of batch size 1 each): one pair directly, more through ``pad_batch`` /
    ``split_batch``, in matcher calls of at most ``max_nodes`` padded nodes (:func:`batch_groups`; None or 0:
    one call).

    ``workers > 1`` (CPU): the calls run concurrently on that many threads, sharing the current torch thread
    count between them (``torch.get_num_threads() // workers`` each, at least one; restored after). One
    call per core with one thread each does more work per core than one call on every core
    (``python -m lightgluestick_lab.bench pairs``); results are the same matches, scores within float32 rounding.

    Returns per pair ``matches0`` [N0] int32, ``matching_scores0`` [N0] float32, ``line_matches0`` [L0]
    int32, ``line_matching_scores0`` [L0] float32."""
    from ..matching.lightgluestick import pad_batch, split_batch

    if max_nodes is not None and (isinstance(max_nodes, bool) or not isinstance(max_nodes, int) or max_nodes < 0):
        raise ValueError(f"max_nodes must be None or an integer >= 0, got {max_nodes!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")

    @torch.inference_mode()  # thread-local: entered in the thread that runs the call
    def call(group: list[int]) -> list[dict[str, torch.Tensor]]:
        if len(group) == 1:
            return [matcher(items[group[0]])]
        data = pad_batch([items[i] for i in group])
        return split_batch(matcher(data), data)

    groups = batch_groups(items, max_nodes)
    workers = min(workers, len(groups))
    if workers <= 1:
        per_group = [call(g) for g in groups]
    else:
        from concurrent.futures import ThreadPoolExecutor

        before = torch.get_num_threads()
        torch.set_num_threads(max(1, before // workers))
        try:
            with ThreadPoolExecutor(workers, thread_name_prefix="lgs-match") as pool:
                per_group = list(pool.map(call, groups))
        finally:
            torch.set_num_threads(before)
    outs = [o for g in per_group for o in g]
    res = []
    for item, o in zip(items, outs, strict=True):
        n_lines = int(item["lines_junc_idx0"].shape[1])
        lm = o.get("line_matches0")
        ls = o.get("line_matching_scores0")
        res.append({
            "matches0": o["matches0"][0].cpu().numpy().astype(np.int32),
            "matching_scores0": o["matching_scores0"][0].float().cpu().numpy(),
            "line_matches0": (lm[0].cpu().numpy().astype(np.int32) if lm is not None
                              else np.full(n_lines, -1, np.int32)),
            "line_matching_scores0": (ls[0].float().cpu().numpy() if ls is not None
                                      else np.zeros(n_lines, np.float32)),
        })
    return res


def weights_digest(matcher: torch.nn.Module) -> str:
    """SHA-256 (16 hex digits) of a model's state dict: names, dtypes, shapes and values."""
    h = hashlib.sha256()
    for k, v in sorted(matcher.state_dict().items()):
        t = v.detach().cpu().contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()[:16]


def _collisions(names: Sequence[str]) -> list[str]:
    by_key: dict[str, list[str]] = {}
    for n in names:
        by_key.setdefault(n.replace("/", "-"), []).append(n)
    return [" = ".join(f"'{n}'" for n in v) for v in by_key.values() if len(v) > 1]


class _ViewCache:
    """The last ``size`` images' matcher inputs (pairs files reuse images: exhaustive, sequential)."""

    def __init__(self, feats: FeaturesFile, device: torch.device, with_image_size: bool, size: int = 64) -> None:
        self.feats, self.device, self.with_size, self.size = feats, device, with_image_size, size
        self._d: OrderedDict[str, dict[str, Any]] = OrderedDict()

    def __getitem__(self, name: str) -> dict[str, Any]:
        if name in self._d:
            self._d.move_to_end(name)
            return self._d[name]
        v = self.feats.view(name, self.device, self.with_size)
        self._d[name] = v
        if len(self._d) > self.size:
            self._d.popitem(last=False)
        return v


def match_pairs(
    features: PathLike,
    pairs: PathLike | Sequence[tuple[str, str]],
    out: PathLike,
    *,
    batch_size: int | None = None,
    batch_nodes: int | None = None,
    workers: int | None = None,
    weights: Any = None,
    matcher: torch.nn.Module | None = None,
    depth_confidence: float = -1.0,
    device: str | torch.device | None = None,
    overwrite: bool = False,
    progress: bool = True,
    rotations: Any = None,
    threads: int | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    rank: RankInfo | None = None,
) -> MatchReport:
    """Match image pairs from ``features`` (written by :func:`~lightgluestick.collection.extract_features`)
    into ``out`` (layout in the module docstring).

    Args:
        features: the features file.
        pairs: a pairs file (``name0 name1`` per line, ``#`` comments), ``"exhaustive"`` (all ``a < b``),
            ``"sequential:N"`` (each image with its next N in sorted name order), or a list of name pairs.
            Repeats and reversed repeats are dropped (the first is kept). Names not in ``features`` are
            refused (``ValueError`` listing them) before any work.
        out: the HDF5 file to write (created, or completed when it exists with the same configuration).
        batch_size: pairs per durable write and, up to ``batch_nodes``, per matcher call; None: 8.
        batch_nodes: cap on the padded nodes of one matcher call (pairs x the largest node count; a batch
            over it is matched in consecutive parts, see :func:`batch_groups`); None: ``CPU_BATCH_NODES``
            (2048) on the CPU, where larger calls run slower per pair, no cap on CUDA; 0: no cap.
        workers: matcher calls of a batch run at once on the CPU, sharing the torch threads (see
            :func:`match_items`); None: the torch thread count on the CPU (one call per core, one thread
            each), 1 on CUDA.
        weights: matcher checkpoint (name or path; default: the default weights of the features' extractor).
        matcher: an already built LightGlueStick instead of ``weights`` (put on ``device``, eval mode).
        depth_confidence: early exit (-1 off, as ``lightgluestick match``), decided per pair.
        device: None = CUDA when available (``cuda:LOCAL_RANK`` in a sharded run).
        overwrite, progress, threads, timeout_s, rank: as in
            :func:`~lightgluestick.collection.extract_features` (tqdm in pairs/s).
        rotations: None, or the quarter turns (degrees) ``extract`` searched with the same ``rotations``
            (which decided each image's turn; the matches index keypoints in the given images' pixels); a
            features file extracted without them, or with other turns, is a ValueError before any work.

    Sharded (``torchrun --nproc_per_node=K``, :mod:`lightgluestick.collection.distributed`): batch ``b`` of
    the pairs left goes to rank ``b % K``, each rank stores its parts and rank 0 merges them in the pairs'
    order: the same output for every ``K`` (bitwise for the same ``threads``: CPU rounding may depend on
    the thread count).

    Returns the :class:`MatchReport` (pairs with an unreadable image in ``report.skipped``); rank 0's lists
    every rank's pairs, the others' their own.
    """
    if rotations is not None:
        check_extracted_rotations(features, rotations)
    info = rank_from_env() if rank is None else rank
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1):
        raise ValueError(f"batch_size must be None or an integer >= 1, got {batch_size!r}")
    if batch_nodes is not None and (isinstance(batch_nodes, bool) or not isinstance(batch_nodes, int) or batch_nodes < 0):
        raise ValueError(f"batch_nodes must be None or an integer >= 0, got {batch_nodes!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be None or an integer >= 1, got {workers!r}")
    n_threads = threads_per_rank(info.world_size, threads) if (info.distributed or threads is not None) else None
    wanted = rank_device(device, info)
    cuda = wants_cuda(wanted)
    before = torch.get_num_threads()
    if n_threads is not None:
        torch.set_num_threads(n_threads)
    try:
        with RankGroup(info, cuda=cuda, timeout_s=timeout_s) as group:
            return _match_pairs(group, features, pairs, Path(out), wanted, batch_size=batch_size,
                                batch_nodes=batch_nodes, workers=workers, weights=weights,
                                matcher=matcher, depth_confidence=depth_confidence, overwrite=overwrite,
                                progress=progress)
    finally:
        torch.set_num_threads(before)


def check_extracted_rotations(features: PathLike, rotations: Any) -> None:
    """``features`` was extracted with the rotation search over ``rotations`` (same turns, any order), else
    a ValueError saying how to extract it."""
    from ..rotation import check_rotations

    wanted = sorted(check_rotations(rotations))
    with FeaturesFile(features) as feats:
        stored = feats.config.get("rotations")
    if stored is None or sorted(stored) != wanted:
        have = "no rotation search" if stored is None else f"--rotations {','.join(str(v) for v in stored)}"
        raise ValueError(f"'{features}' was extracted with {have}: each image's turn is decided when it is "
                         f"extracted; run 'lightgluestick extract --rotations {','.join(str(v) for v in wanted)}' first")


def _prepare(features, pairs, out: Path, device, batch_size, weights, matcher, depth_confidence):
    """Every rank's checks (before any work) and its matcher: ``(feats, listed pairs, matcher, config, dev, B)``."""
    from ..frontend import resolve_device
    from ..weights import matcher_weights

    dev = resolve_device(device)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if batch_size is None:
        batch_size = 8
    feats = FeaturesFile(features)
    try:
        if same_file(out, feats.path):
            raise ValueError(f"output '{out}' is the features file: refusing to overwrite an input")
        if isinstance(pairs, (str, os.PathLike)) and Path(pairs).is_file() and same_file(out, pairs):
            raise ValueError(f"output '{out}' is the pairs file '{pairs}': refusing to overwrite an input")
        names = [n for n, _ in feats.entries.items()]
        if isinstance(pairs, (str, os.PathLike)):
            listed = pairs_from_spec(pairs, names)
        else:
            listed = [(str(a), str(b)) for a, b in pairs]
        listed = unique_pairs(listed)
        if not listed:
            what = f"'{os.fspath(pairs)}'" if isinstance(pairs, (str, os.PathLike)) else "the list given"
            raise ValueError(f"no pair to match: {what} gives no pair ({len(names)} image(s) in "
                             f"'{feats.path}')")
        used = sorted({n for p in listed for n in p})
        missing = [n for n in used if n not in feats.entries]
        if missing:
            hint = (f"; '{parts_dir(feats.path)}' exists: an interrupted extract, run it again to finish the file"
                    if feats.interrupted else "")
            raise ValueError(f"the pairs name {len(missing)} image(s) not in the features file '{feats.path}': "
                             f"{describe_names(missing)}{hint}")
        clash = _collisions(used)
        if clash:
            raise ValueError(f"image names that give the same pair group once '/' becomes '-' (hloc's pair names): "
                             f"{'; '.join(clash[:3])}" + (f" (and {len(clash) - 3} more)" if len(clash) > 3 else ""))

        if matcher is None:
            from ..matching import LightGlueStick

            weights = matcher_weights(weights, feats.config["frontend"].get("features"))
            matcher = LightGlueStick(weights=weights, input_dim=feats.descriptor_dim,
                                     depth_confidence=depth_confidence, width_confidence=-1).eval()
        elif weights is not None:
            raise TypeError("pass either a matcher or weights, not both")
        matcher = matcher.to(dev).eval()
        from ..matching.validate import check_descriptor_dim

        check_descriptor_dim(getattr(getattr(matcher, "conf", None), "input_dim", None), feats.descriptor_dim,
                             "the matcher's weights", f"the features of '{feats.path}'")
        conf = getattr(matcher, "conf", None)
        conf_d = conf.to_dict() if hasattr(conf, "to_dict") else {}
        conf_d.pop("checkpointed", None)
        config = {"features": feats.config, "matcher": conf_d, "weights_sha256": weights_digest(matcher),
                  "with_image_size": not feats.official}
    except BaseException:
        feats.close()
        raise
    return feats, listed, matcher, config, dev, batch_size


def _match_pairs(group: RankGroup, features, pairs, out: Path, device, *, batch_size, batch_nodes, workers,
                 weights, matcher, depth_confidence, overwrite, progress) -> MatchReport:
    from tqdm import tqdm

    from .. import __version__

    info = group.info
    feats = None
    store: H5Store | None = None
    err: BaseException | None = None
    try:
        feats, listed, matcher, config, dev, batch_size = _prepare(features, pairs, out, device, batch_size,
                                                                   weights, matcher, depth_confidence)
    except Exception as exc:  # noqa: BLE001 - every rank learns of it in check()
        err = exc
    try:
        group.check(err, "checking the inputs")
        store_args = dict(fmt=MATCHES_FORMAT, config=config, marker="matches0",
                          attrs={"lightgluestick_version": __version__})
        # rank 0 alone reads what is done (and removes a killed run's temporary files); the others wait
        plan = None
        err = None
        if info.rank == 0:
            try:
                store = H5Store(out, overwrite=overwrite, entry_attrs=("fingerprint0", "fingerprint1"),
                                **store_args)
                plan = _plan(feats, listed, store)
            except Exception as exc:  # noqa: BLE001
                err = exc
        group.check(err, "reading the output")
        todo, already, skipped, redone, base = group.broadcast(plan)
        if info.rank != 0:
            store = H5Store(out, scan=False, **store_args)
        report = MatchReport(path=out, already=list(already), skipped=list(skipped), redone=list(redone),
                             rank=info.rank, world_size=info.world_size)

        if batch_nodes is None:
            batch_nodes = 0 if dev.type == "cuda" else CPU_BATCH_NODES
        if workers is None:
            workers = 1 if dev.type == "cuda" else max(1, torch.get_num_threads())
        mine = shard(todo, batch_size, info)
        cache = _ViewCache(feats, dev, not feats.official, size=max(64, 4 * batch_size))
        desc = f"match {out.name}" + (f" ({info})" if info.distributed else "")
        err = None
        t0 = time.perf_counter()
        try:
            with tqdm(total=sum(len(b) for _, b in mine), desc=desc, unit="pair",
                      disable=not progress or info.rank != 0, dynamic_ncols=True) as bar:
                for b, batch in mine:
                    items = [pair_item(cache[a], cache[c]) for a, c in batch]
                    results = match_items(matcher, items, batch_nodes, workers if dev.type != "cuda" else 1)
                    entries = {names_to_pair(a, c): Entry(datasets=r, attrs={
                        "name0": a, "name1": c, "fingerprint0": feats.fingerprint(a),
                        "fingerprint1": feats.fingerprint(c)}) for (a, c), r in zip(batch, results, strict=True)}
                    store.write(entries, index=base + b)
                    report.matched.extend(batch)
                    bar.update(len(batch))
        except Exception as exc:  # noqa: BLE001
            err = exc
        report.seconds = time.perf_counter() - t0
        if info.distributed:  # also the barrier before the merge
            group.check(err, "matching (the finished batches are kept: run again to resume)")
            done_by = group.gather((report.matched, report.seconds), "collecting the ranks' results")
            if info.rank == 0:
                rank_of = {p: i for i, p in enumerate(todo)}
                report.matched = sorted((p for m, _ in done_by for p in m), key=rank_of.__getitem__)
                report.seconds = max(s for _, s in done_by)
        elif err is not None:
            raise err
        if info.rank == 0:
            store.finish()
    finally:
        if store is not None:
            store.close()
        if feats is not None:
            feats.close()
    return report


def _plan(feats: FeaturesFile, listed: Sequence[tuple[str, str]], store: H5Store):
    """``(todo, already, skipped, redone, base)`` of a run: a listed pair stored (in either order) with the
    fingerprints of the current features is done; one stored with other fingerprints (or none) is matched
    again and its stale group left out of the merged file (:meth:`H5Store.drop`)."""
    done = store.entries
    todo, already, skipped, redone, stale = [], [], [], [], []
    for a, b in listed:
        fresh, old = False, []
        for key, x, y in ((names_to_pair(a, b), a, b), (names_to_pair(b, a), b, a)):
            if key not in done or key in old:
                continue
            info = store.info.get(key, {})
            ok = (done[key] is None and feats.entries.get(x) is None and feats.entries.get(y) is None
                  and info.get("fingerprint0") == feats.fingerprint(x)
                  and info.get("fingerprint1") == feats.fingerprint(y))
            if ok:
                fresh = True
            else:
                old.append(key)
        stale.extend(old)
        if fresh:
            already.append((a, b))
            continue
        bad = a if feats.entries[a] is not None else b if feats.entries[b] is not None else None
        if bad is not None:
            skipped.append((a, b, bad, feats.entries[bad] or ""))
            continue
        if old:
            redone.append((a, b))
        todo.append((a, b))
    for n in sorted({x for p in todo for x in p}):  # every image to match, checked before the work
        feats.checked(n, not feats.official)
    store.drop(stale)
    return todo, already, skipped, redone, store.next_index


def skipped_summary(skipped: Sequence[tuple[str, str, str, str]], limit: int = 3) -> str:
    """One line naming the images whose pairs were skipped (with their reasons) and the pair counts."""
    per: OrderedDict[str, list[Any]] = OrderedDict()
    for _, _, bad, why in skipped:
        per.setdefault(bad, [0, why])[0] += 1
    items = list(per.items())
    shown = "; ".join(f"'{n}' ({k} pair(s): {why})" for n, (k, why) in items[:limit])
    more = f"; and {len(items) - limit} more image(s)" if len(items) > limit else ""
    return (f"skipped {len(skipped)} pair(s) with an image that extract could not use: {shown}{more}")


__all__ = ["match_pairs", "MatchReport", "MATCHES_FORMAT", "FeaturesFile", "pair_item", "match_items", "batch_groups",
           "CPU_BATCH_NODES",
           "weights_digest", "skipped_summary"]
