"""Crash-safe, resumable HDF5 outputs (``features.h5`` of ``extract``, ``matches.h5`` of ``match-pairs``).

An HDF5 file open for writing is not crash-safe (``kill -9`` can leave cached entries unwritten, or a file
HDF5 cannot open), so the output ``out`` is never open for writing while work is done: each finished batch
is its own small file ``<out>.parts/part_<k>.h5``, written under a temporary name, fsynced and renamed (a
part exists only complete); :meth:`H5Store.finish` merges ``out`` and the parts into a temporary copy,
fsyncs it, renames it onto ``out`` and removes ``<out>.parts`` (meanwhile the disk holds the output twice).
After a kill at any moment ``out`` is the last finished run's file and the parts every batch since; a rerun
with the same configuration takes both as done and merges at its end (a later part wins for an entry).

An *entry* is a group named by a path (``'/'`` nests groups, as in hloc's files) that holds the dataset
``marker`` or an attribute ``error`` (a failed input, recorded so that later steps can name it). Every file
carries the attributes ``format`` and ``config`` (JSON): another configuration is refused unless
``overwrite``, which replaces ``out`` only by a whole new version (``<out>.parts`` is marked
``replaces-output``: the old entries are neither done nor merged; the old ``out`` stays readable until
:meth:`H5Store.finish`; a rerun continues the replacement). One writer per output
(:class:`~lightgluestick.durable.OutputLock` from creation to :meth:`H5Store.finish` or ``close``); a full
disk is a :class:`~lightgluestick.durable.StorageError` naming the file, the output and parts kept.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import sys
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..durable import (
    OutputLock,
    check_output_kind,
    check_room,
    fsync_dir,
    replace_durably,
    resolve_output,
    storage_error,
    write_atomically,
)

PathLike = str | os.PathLike

_PART_RE = re.compile(r"part_(\d+)\.h5")

#: the file in ``<out>.parts`` that marks its parts as a replacement of ``out`` (``overwrite``)
REPLACES = "replaces-output"


@dataclass
class Entry:
    """One output group: ``datasets`` (name -> array) and ``attrs`` (name -> scalar, string or array)."""

    datasets: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)


def parts_dir(path: PathLike) -> Path:
    """The folder ``<path>.parts`` where a run keeps its finished batches until it merges them."""
    path = Path(path)
    return path.with_name(path.name + ".parts")


def first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def iter_entries(f, marker: str) -> Iterator[tuple[str, str | None]]:
    """``(name, error)`` of every entry of an open HDF5 file or group (``error`` None for a good one)."""
    import h5py

    found: list[tuple[str, str | None]] = []

    def visit(name: str, obj) -> None:
        if isinstance(obj, h5py.Group):
            if marker in obj and isinstance(obj[marker], h5py.Dataset):
                found.append((name, None))
            elif "error" in obj.attrs:
                found.append((name, str(obj.attrs["error"])))

    f.visititems(visit)
    return iter(found)


def _config_diff(stored: str | None, ours: str) -> str:
    """A short description of what differs between two configuration JSONs (for the refusal message)."""
    try:
        a, b = json.loads(stored) if stored else {}, json.loads(ours)
    except (TypeError, ValueError):
        return "no readable configuration in the file"

    def flat(d: Any, prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        if isinstance(d, dict):
            for k, v in d.items():
                out.update(flat(v, f"{prefix}{k}."))
        else:
            out[prefix[:-1]] = d
        return out

    fa, fb = flat(a), flat(b)
    keys = sorted(k for k in set(fa) | set(fb) if fa.get(k, "<absent>") != fb.get(k, "<absent>"))
    if not keys:
        return "same configuration, other format"
    shown = ", ".join(f"{k}: {json.dumps(fa.get(k, '<absent>'))} in the file, {json.dumps(fb.get(k, '<absent>'))} now"
                      for k in keys[:3])
    return shown + (f" (and {len(keys) - 3} more)" if len(keys) > 3 else "")


def _warn(message: str) -> None:
    print(f"lightgluestick: warning: {message}", file=sys.stderr)


class H5Store:
    """A crash-safe, resumable HDF5 output with one writer (see the module docstring).

    Args:
        path: the output file (a symbolic link is followed: its target is locked and replaced).
        fmt: the ``format`` attribute (e.g. ``"lightgluestick-features-v1"``).
        config: what determines the entries' content (JSON-serialisable); an output with another ``fmt``
            or ``config`` is refused (``ValueError``) unless ``overwrite``.
        marker: the dataset whose presence makes a group an entry.
        attrs: further file attributes written on :meth:`finish` (not compared, e.g. the package version).
        overwrite: replace the output by this run's entries (the old one stays until :meth:`finish`).
        warn: called with a one-line message for recoverable damage (a part HDF5 cannot read).
        scan: lock, read ``path`` and the parts, remove killed writers' temporary files. False: a writer
            only (nothing read or locked), for the other processes of a sharded run (:mod:`.distributed`).
        entry_attrs: entry attributes collected into :attr:`info` while scanning.

    Attributes:
        entries: ``{name: error}`` already stored (``error``: None, or a failed input's message).
        info: ``{name: {attribute: value}}`` of the ``entry_attrs`` of those.
        replacing: this run's parts replace ``path`` (``overwrite``, or the rerun of an interrupted one).

    Raises:
        ~lightgluestick.durable.OutputLocked: another process is writing ``path``.
    """

    def __init__(self, path: PathLike, fmt: str, config: Mapping[str, Any], marker: str,
                 attrs: Mapping[str, Any] | None = None, overwrite: bool = False,
                 warn: Callable[[str], None] = _warn, scan: bool = True,
                 entry_attrs: tuple[str, ...] = ()) -> None:
        self.path = resolve_output(path)  # a symbolic link: its target is locked and replaced, the link stays
        self.parts = parts_dir(self.path)
        self.fmt = str(fmt)
        self.config_json = json.dumps(config, sort_keys=True)
        self.marker = str(marker)
        self.attrs = dict(attrs or {})
        self.warn = warn
        self.entry_attrs = tuple(entry_attrs)
        self.entries: dict[str, str | None] = {}
        self.info: dict[str, dict[str, Any]] = {}
        self.replacing = False
        self._drop: set = set()
        self._next = 0
        self._lock: OutputLock | None = None
        if not scan:
            return
        if self.path.exists() and not self.path.is_file():
            raise ValueError(f"output '{self.path}' is not a file")
        check_output_kind(self.path, "hdf5", "output")  # an image or a document is never replaced
        self._lock = OutputLock(self.path).acquire()
        try:
            if overwrite:
                self._start_replacement()
            self.replacing = (self.parts / REPLACES).is_file()
            if not self.replacing:
                self._read_output()
            self._scan_parts()
        except BaseException:
            self.close()
            raise

    @property
    def next_index(self) -> int:
        """The index the next part gets (one more than the largest part on disk when scanned)."""
        return self._next

    def close(self) -> None:
        """Release the output's lock (the parts and the output stay as they are)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> H5Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ reading what is there
    def _collect(self, f, where: Path) -> None:
        """Take the entries of ``f`` (an open file of this store), or a ValueError naming ``where`` when it
        was written with another format or configuration."""
        stored = f.attrs.get("config")
        if f.attrs.get("format") != self.fmt or stored != self.config_json:
                raise ValueError(f"'{where}' was written with another configuration or by another program "
                             f"({_config_diff(stored if isinstance(stored, str) else None, self.config_json)}): "
                             f"pass --overwrite (overwrite=True) to replace it, or choose another output")
        for name, err in iter_entries(f, self.marker):
            self.entries[name] = err
            if self.entry_attrs:
                a = f[name].attrs
                self.info[name] = {k: a[k] for k in self.entry_attrs if k in a}

    def _start_replacement(self) -> None:
        """``overwrite``: the parts of an earlier run go, the parts folder is marked as a replacement."""
        try:
            if self.parts.exists():
                shutil.rmtree(self.parts)
            self.parts.mkdir(parents=True)
            marker = self.parts / REPLACES
            with open(marker, "w") as fh:
                fh.write(f"the parts in this folder replace '{self.path.name}'\n")
                fh.flush()
                os.fsync(fh.fileno())
            fsync_dir(self.parts)
        except OSError as exc:
            raise (storage_error(exc, self.parts) or exc) from None

    def _read_output(self) -> None:
        import h5py

        if not self.path.exists():
            return
        try:
            with h5py.File(self.path, "r") as f:
                self._collect(f, self.path)
        except OSError as exc:
            raise ValueError(f"'{self.path}' exists but HDF5 cannot read it ({first_line(exc)}): remove it or "
                             f"pass --overwrite (overwrite=True)") from None

    def _part_files(self) -> list[tuple[int, Path]]:
        if not self.parts.is_dir():
            return []
        found = ((_PART_RE.fullmatch(p.name), p) for p in self.parts.iterdir())
        return sorted((int(m.group(1)), p) for m, p in found if m)

    def _scan_parts(self) -> None:
        import h5py

        if self.parts.exists() and not self.parts.is_dir():
            raise ValueError(f"'{self.parts}' is a file, not the parts folder of '{self.path}': remove it")
        if not self.parts.is_dir():
            return
        for p in sorted(self.parts.iterdir()):
            if p.name.startswith("."):  # .part_*.tmp<pid>, .merge.h5.tmp<pid>: a writer killed before its rename
                p.unlink()
        for k, p in self._part_files():
            self._next = max(self._next, k + 1)
            try:
                with h5py.File(p, "r") as g:
                    self._collect(g, self.parts)
            except OSError as exc:  # cannot happen with atomic renames, but disks fail: redo its entries
                self.warn(f"removed '{p}', which HDF5 cannot read ({first_line(exc)}); its entries are computed again")
                p.unlink()

    # ------------------------------------------------------------------ writing
    def _write_attrs(self, f) -> None:
        f.attrs.update({"format": self.fmt, "config": self.config_json, **self.attrs})

    @staticmethod
    def _write_entry(f, name: str, entry: Entry) -> None:
        if name in f:
            del f[name]
        g = f.create_group(name)
        for k, v in entry.datasets.items():
            g.create_dataset(k, data=np.asarray(v))
        for k, v in entry.attrs.items():
            g.attrs[k] = v

    def drop(self, names) -> None:
        """Leave the (stale) entries ``names`` out of the merge; one written again in a part keeps that version."""
        self._drop.update(names)

    def write(self, entries: Mapping[str, Entry], index: int | None = None) -> Path | None:
        """Store ``entries`` durably as the next part file and return its path (None: no entries); then a kill
        cannot lose them. ``index``: the part's number instead (a sharded run's processes number their parts
        from one base, so the merge follows the work's order). Raises
        :class:`~lightgluestick.durable.StorageError` for a full disk (the finished parts are kept)."""
        import h5py

        if not entries:
            return None
        if index is not None and (isinstance(index, bool) or not isinstance(index, int) or index < 0):
            raise ValueError(f"part index must be an integer >= 0, got {index!r}")
        k = self._next if index is None else index
        final = self.parts / f"part_{k:07d}.h5"
        # built in memory, then written as plain bytes (temporary name, fsync, rename): a write the disk
        # refuses is then an OSError of this process, never a half-flushed HDF5 file held open by HDF5
        buf = io.BytesIO()
        with h5py.File(buf, "w") as g:
            self._write_attrs(g)
            for name, entry in entries.items():
                self._write_entry(g, name, entry)
        try:
            self.parts.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise (storage_error(exc, self.parts) or exc) from None
        write_atomically(final, buf.getvalue())
        self._next = max(self._next, k + 1)
        for name, entry in entries.items():
            self.entries[name] = None if entry.datasets or "error" not in entry.attrs else str(entry.attrs["error"])
            if self.entry_attrs:
                self.info[name] = {a: entry.attrs[a] for a in self.entry_attrs if a in entry.attrs}
        return final

    def finish(self) -> Path:
        """Merge ``path`` (unless replacing it) and the parts durably onto ``path`` (created empty where there
        is none), remove the parts and return ``path``. Raises :class:`~lightgluestick.durable.StorageError`
        for a full disk (``path`` and the parts are kept: a rerun merges again)."""
        import h5py

        parts = self._part_files()
        keep_old = self.path.exists() and not self.replacing
        if not parts and keep_old and not self._drop:
            if self.parts.is_dir():
                shutil.rmtree(self.parts)
            self.close()
            return self.path
        tmp = self.parts / f".merge.h5.tmp{os.getpid()}"
        need = (self.path.stat().st_size if keep_old else 0) + sum(p.stat().st_size for _, p in parts)
        check_room(self.parts if self.parts.is_dir() else self.path.parent, need, self.path)
        try:
            self.parts.mkdir(parents=True, exist_ok=True)
            if keep_old:
                shutil.copyfile(self.path, tmp)
            with h5py.File(tmp, "a") as f:
                for name in sorted(self._drop):
                    if name in f:
                        del f[name]
                for _, p in parts:
                    with h5py.File(p, "r") as g:
                        for name, _ in iter_entries(g, self.marker):
                            if name in f:
                                del f[name]
                            parent, _, leaf = name.rpartition("/")
                            dst = f.require_group(parent) if parent else f
                            g.copy(g[name], dst, name=leaf)
                self._write_attrs(f)
            replace_durably(tmp, self.path)
        except (OSError, RuntimeError) as exc:
            raise (storage_error(exc, self.path) or exc) from None
        finally:
            if tmp.exists():
                tmp.unlink()
        shutil.rmtree(self.parts)
        self.replacing = False
        self.close()
        return self.path


__all__ = ["Entry", "H5Store", "iter_entries", "parts_dir", "REPLACES"]
