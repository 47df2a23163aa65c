"""Sharding a collection step over the processes that ``torchrun`` starts (``torch.distributed``).

>>> # torchrun --nproc_per_node=2 -m lightgluestick match-pairs --features f.h5 --pairs exhaustive --out m.h5

torchrun's variables (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` / ``MASTER_PORT``) make a
step one of ``K`` ranks; ``WORLD_SIZE`` unset or 1 is an ordinary run. The group's backend is ``gloo`` on
the CPU and ``cpu:gloo,cuda:nccl`` on CUDA (the small Python objects exchanged and the barriers go over
gloo, touching no CUDA memory or stream); each CUDA rank uses ``cuda:LOCAL_RANK`` unless given an index.

How a step uses the group (:func:`~lightgluestick.collection.match_pairs`; ``extract_features`` the same
with groups of ``flush_every`` images):

1. every rank checks the inputs; :meth:`RankGroup.check` makes every rank raise (naming the failed rank)
   instead of leaving the others waiting;
2. rank 0 alone reads what the output holds (and removes a killed run's temporary files), then broadcasts
   the work left and the first free part index;
3. batch ``b`` of the work, in order, goes to rank ``b % K`` and is stored as part ``base + b``: the parts,
   and so the merge, do not depend on ``K``;
4. a gather (the barrier: a dead rank is reported, a hung one ends in the timeout), then rank 0 merges the
   parts in part order and removes them.

Every wait (set-up, each exchange) times out after ``timeout_s`` (:data:`DEFAULT_TIMEOUT_S`) with a
``RuntimeError`` saying what to do (finished batches stay in ``<out>.parts``: a rerun resumes). Each rank
uses the available CPU cores divided by ``K`` (at least 1) threads unless told a number.
"""

from __future__ import annotations

import datetime
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import torch

from .store import first_line

#: seconds a rank waits for the others (group set-up, each exchange) before it gives up
DEFAULT_TIMEOUT_S = 1800.0

T = TypeVar("T")


@dataclass(frozen=True)
class RankInfo:
    """Where this process stands: ``rank`` in ``[0, world_size)``, ``local_rank`` (its index on this machine)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def __str__(self) -> str:
        return f"rank {self.rank} of {self.world_size}"


def _env_int(env: Any, name: str, default: int | None) -> int | None:
    raw = env.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        return int(raw)
    except ValueError:
        raise ValueError(f"environment variable {name}={raw!r} is not an integer (torchrun sets it)") from None


def rank_from_env(env: Any | None = None) -> RankInfo:
    """This process's :class:`RankInfo` from torchrun's variables (``os.environ`` by default); a single
    process when ``WORLD_SIZE`` is unset or 1. Inconsistent values are a ``ValueError`` naming them."""
    env = os.environ if env is None else env
    world = _env_int(env, "WORLD_SIZE", 1)
    if world < 1:
        raise ValueError(f"environment variable WORLD_SIZE={world} must be >= 1")
    if world == 1:
        return RankInfo()
    rank = _env_int(env, "RANK", None)
    if rank is None:
        raise ValueError(f"WORLD_SIZE={world} is set but RANK is not: start the processes with torchrun")
    if not 0 <= rank < world:
        raise ValueError(f"environment variable RANK={rank} is outside [0, WORLD_SIZE={world})")
    local = _env_int(env, "LOCAL_RANK", rank)
    if local < 0:
        raise ValueError(f"environment variable LOCAL_RANK={local} must be >= 0")
    for name in ("MASTER_ADDR", "MASTER_PORT"):
        if not env.get(name):
            raise ValueError(f"WORLD_SIZE={world} is set but {name} is not: start the processes with torchrun")
    return RankInfo(rank, world, local)


def rank_device(device: str | torch.device | None, info: RankInfo) -> str | torch.device | None:
    """The device of one rank: ``cuda:LOCAL_RANK`` for None (when CUDA is available) or a bare ``"cuda"``;
    any other device (an explicit ``cuda:N``, ``cpu``) as given."""
    if not info.distributed:
        return device
    if device is None:
        return f"cuda:{info.local_rank}" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        return device  # resolve_device names the problem
    if dev.type == "cuda" and dev.index is None:
        return f"cuda:{info.local_rank}"
    return device


def wants_cuda(device: str | torch.device | None) -> bool:
    """Whether ``device`` (None: CUDA when available) is a CUDA device; a malformed name counts as not
    CUDA here, the front-end / matcher then names the problem, reported through the rank group."""
    if device is None:
        return torch.cuda.is_available()
    try:
        return torch.device(device).type == "cuda"
    except (RuntimeError, ValueError, TypeError):
        return False


def threads_per_rank(world_size: int, threads: int | None = None) -> int:
    """``threads`` when given (>= 1), else the CPU cores this process may use divided by ``world_size``
    (at least 1)."""
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
        return threads
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, cores // max(1, world_size))


class RankFailure(RuntimeError):
    """Another rank failed or could not be reached."""


class RankGroup:
    """The process group of a sharded step (module docstring), a context manager, for this process's ``info``
    (:func:`rank_from_env`); ``cuda`` (the same on every rank) adds NCCL; ``timeout_s``: the wait for the others
    in the set-up and every exchange. A single process needs no group (every method works locally); an
    existing default group is used and left open.
    """

    def __init__(self, info: RankInfo, cuda: bool = False, timeout_s: float = DEFAULT_TIMEOUT_S) -> None:
        if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not timeout_s > 0:
            raise ValueError(f"timeout must be a number of seconds > 0, got {timeout_s!r}")
        self.info = info
        self.timeout_s = float(timeout_s)
        self._owned = False
        self.backend: str | None = None
        if not info.distributed:
            return
        import torch.distributed as dist

        if not dist.is_available():
            raise RuntimeError(f"{info}: this torch build has no torch.distributed")
        if dist.is_initialized():
            if dist.get_world_size() != info.world_size or dist.get_rank() != info.rank:
                raise ValueError(f"the existing process group (rank {dist.get_rank()} of {dist.get_world_size()}) "
                                 f"disagrees with the environment ({info})")
            self.backend = str(dist.get_backend())
            return
        # NCCL's communicators are made at the first CUDA collective (none here): a rank whose device
        # turns out to be wrong still joins, and reports through check()
        self.backend = "cpu:gloo,cuda:nccl" if cuda else "gloo"
        try:
            dist.init_process_group(self.backend, init_method="env://", rank=info.rank, world_size=info.world_size,
                                    timeout=datetime.timedelta(seconds=self.timeout_s))
        except Exception as exc:  # noqa: BLE001 - a timeout or a refused connection: say what to do
            raise RankFailure(f"{info}: could not join the other ranks ({self.backend}) within {self.timeout_s:g} s: "
                              f"{first_line(exc)} (did every rank start? see their messages)") from None
        self._owned = True

    # ------------------------------------------------------------------ exchanges
    def _collective(self, what: str, fn: Callable[[], T]) -> T:
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - a rank died (connection closed) or hangs (timeout)
            raise RankFailure(f"{self.info}: lost the other ranks while {what} (a rank failed or hangs: see its "
                              f"message; waited at most {self.timeout_s:g} s): {first_line(exc)}") from None

    def gather(self, obj: Any, what: str = "exchanging results") -> list[Any]:
        """Every rank's ``obj``, in rank order (a collective: every rank must call it)."""
        if not self.info.distributed:
            return [obj]
        import torch.distributed as dist

        out: list[Any] = [None] * self.info.world_size
        self._collective(what, lambda: dist.all_gather_object(out, obj))
        return out

    def broadcast(self, obj: Any, what: str = "receiving the work from rank 0") -> Any:
        """Rank 0's ``obj`` on every rank (a collective)."""
        if not self.info.distributed:
            return obj
        import torch.distributed as dist

        box = [obj if self.info.rank == 0 else None]
        self._collective(what, lambda: dist.broadcast_object_list(box, src=0))
        return box[0]

    def check(self, error: BaseException | None, what: str) -> None:
        """Agree on the outcome of a step every rank did (``error``: this rank's exception or None).

        Raises (on every rank) when any rank failed: this rank's own exception as it is; else, for the
        first failed rank, a ``ValueError`` (bad input there) or :class:`RankFailure` naming it."""
        mine = None if error is None else (isinstance(error, (ValueError, TypeError, FileNotFoundError)),
                                           f"{type(error).__name__}: {first_line(error)}", first_line(error))
        outcomes = self.gather(mine, what)
        if error is not None:
            raise error
        for r, (bad_input, full, msg) in ((r, o) for r, o in enumerate(outcomes) if o is not None):
            if bad_input:
                raise ValueError(f"rank {r} of {self.info.world_size} refused the input while {what}: {msg}")
            raise RankFailure(f"rank {r} of {self.info.world_size} failed while {what}: {full}")

    def close(self) -> None:
        if self._owned:
            import torch.distributed as dist

            try:
                dist.destroy_process_group()
            except Exception:  # noqa: BLE001 - the group is going away anyway
                pass
            self._owned = False

    def __enter__(self) -> RankGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def shard(items: Sequence[T], batch_size: int, info: RankInfo) -> list[tuple[int, list[T]]]:
    """This rank's batches of ``items``: ``(b, items[b*B:(b+1)*B])`` for every batch ``b`` with
    ``b % world_size == rank``, in order."""
    n = (len(items) + batch_size - 1) // batch_size
    return [(b, list(items[b * batch_size:(b + 1) * batch_size]))
            for b in range(info.rank, n, info.world_size)]


__all__ = ["RankInfo", "RankGroup", "RankFailure", "rank_from_env", "rank_device", "threads_per_rank", "shard",
           "DEFAULT_TIMEOUT_S"]
