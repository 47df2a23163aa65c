"""Durable outputs (layer 1), shared by every writer of the package (the HDF5 stores, the COLMAP export, the
plots, the lab's row files, the ONNX export, the CLI's JSON): crash-safe publication (:func:`replace_durably`,
:func:`write_atomically`: the old file or the whole new one), the one-writer lock (:class:`OutputLock`, a
``flock`` on ``<output>.lock`` that names its holder and dies with its process), "disk full" / "not allowed"
in one :class:`StorageError` naming the path (:func:`storage_error`, also from HDF5's and SQLite's message
text) and output-vs-input checks (:func:`same_file`). A symbolic-link output is followed to its target, which
is locked and replaced (the link stays a link).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import socket
import sys
import threading
from pathlib import Path
from typing import Union

PathLike = Union[str, "os.PathLike[str]"]

#: errno values that mean "no room": full disk, full quota, over the process's file-size limit
NO_SPACE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
#: errno values that mean "not allowed to write here"
DENIED_ERRNOS = frozenset({errno.EACCES, errno.EPERM, errno.EROFS})

_ERRNO_IN_TEXT = re.compile(r"errno\s*=\s*(\d+)")
_NO_SPACE_TEXT = ("no space left on device", "disk quota exceeded", "file too large", "database or disk is full")


class StorageError(ValueError):
    """The environment refused a write (disk full, permissions): the message names the path and the cause (a
    ValueError: the CLI reports it in one line, exit code 2)."""


class OutputLocked(ValueError):
    """Another process holds the output's lock (the message names it: pid, host, command)."""


# ---------------------------------------------------------------------------------------------- fsync
def fsync_dir(folder: PathLike) -> None:
    """Make a rename inside ``folder`` durable (a no-op where a directory cannot be opened, e.g. Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def resolve_output(path: PathLike) -> Path:
    """The file an output path stands for: a symbolic link (also to a missing target) followed to its target."""
    return Path(os.path.realpath(path))


def replace_durably(tmp: PathLike, final: PathLike) -> None:
    """Publish a finished file: fsync ``tmp``, then :func:`move_durably` onto ``final``. After a kill at any
    moment ``final`` is either the old file or the whole new one."""
    target = resolve_output(final)
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    move_durably(tmp, target)


def move_durably(src: PathLike, final: PathLike) -> None:
    """Rename ``src`` (a finished file or folder) onto ``final`` (atomic; a link followed, :func:`resolve_output`)
    and fsync the folder: the one place the package renames anything into place. A file on another file
    system is first copied (and fsynced) beside the target."""
    target = resolve_output(final)
    try:
        os.replace(src, target)
    except OSError as exc:
        if exc.errno != errno.EXDEV or not os.path.isfile(src):
            raise
        near = temp_name(target)
        try:
            shutil.copyfile(src, near)
            with open(near, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(near, target)
        finally:
            if near.exists():
                near.unlink()
        os.unlink(src)
    fsync_dir(target.parent)


def umask_mode(base: int = 0o666) -> int:
    """``base`` under this process's umask: the mode ``open()`` gives a new file (``mkstemp`` gives 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return base & ~mask


def temp_name(final: PathLike) -> Path:
    """``.<name>.tmp<pid>`` beside ``final``: its name while written (same folder: an atomic rename)."""
    final = Path(final)
    return final.with_name(f".{final.name}.tmp{os.getpid()}")


def write_atomically(path: PathLike, data: bytes | str) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` (a link: its target) through a fsynced temporary file renamed
    into place: the old file or the whole new one. Raises :class:`StorageError` (full disk, refused write)."""
    path = Path(path)
    tmp = temp_name(resolve_output(path))
    raw = data.encode() if isinstance(data, str) else bytes(data)
    try:
        with open(tmp, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        move_durably(tmp, path)
    except OSError as exc:
        raise (storage_error(exc, path) or exc) from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def check_room(folder: PathLike, need: int, path: PathLike) -> None:
    """Raise :class:`StorageError` naming ``path`` when ``need`` bytes exceed ``folder``'s free space or this
    process's ``RLIMIT_FSIZE``: before a write whose failure midway would leave a file half written."""
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        free = None
    if free is not None and need > free:
        raise StorageError(f"cannot write '{path}': no space left on device ({need} bytes needed, {free} free); "
                           f"the previous output is kept, free some space and run again")
    try:
        import resource

        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    except (ImportError, OSError, ValueError):
        return
    if limit != resource.RLIM_INFINITY and need > limit:
        raise StorageError(f"cannot write '{path}': no space left: the file-size limit of this process is "
                           f"reached (File too large: {need} bytes needed, limit {limit}); the previous output "
                           f"is kept, free some space and run again")


# ---------------------------------------------------------------------------------------------- errors
def _errno_of(exc: BaseException) -> int | None:
    code = getattr(exc, "errno", None)
    if isinstance(code, int):
        return code
    m = _ERRNO_IN_TEXT.search(str(exc))
    return int(m.group(1)) if m else None


def storage_error(exc: BaseException, path: PathLike) -> StorageError | None:
    """A :class:`StorageError` naming ``path`` when ``exc`` says the disk is full or the write was refused
    (from its errno, or from the text HDF5 / SQLite put it in); None for any other error."""
    code = _errno_of(exc)
    text = str(exc).lower()
    if code in NO_SPACE_ERRNOS or any(t in text for t in _NO_SPACE_TEXT):
        why = os.strerror(code) if code in NO_SPACE_ERRNOS else "no space left on device"
        if code == errno.EFBIG:
            why = "no space left: the file-size limit of this process is reached (File too large)"
        return StorageError(f"cannot write '{path}': {why}; the previous output is kept, free some space "
                            f"and run again")
    if code in DENIED_ERRNOS:
        return StorageError(f"cannot write '{path}': {os.strerror(code)}")
    return None


# ---------------------------------------------------------------------------------------------- same file
def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` are one file: the same resolved path, or (both existing) the same inode."""
    a, b = Path(a), Path(b)
    try:
        if os.path.realpath(a) == os.path.realpath(b):
            return True
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return False


#: the kinds of file the package writes, each with its description and a test of its first bytes
OUTPUT_KINDS = {
    "hdf5": ("an HDF5 file", lambda head: head.startswith(b"\x89HDF\r\n\x1a\n")),
    "sqlite": ("a SQLite database", lambda head: head.startswith(b"SQLite format 3\x00")),
    "png": ("a PNG image", lambda head: head.startswith(b"\x89PNG\r\n\x1a\n")),
    "json": ("a JSON file", lambda head: head.lstrip()[:1] in (b"{", b"[")),
}


def check_output_kind(path: PathLike, kind: str, what: str) -> None:
    """A ValueError naming ``what`` unless a file at ``path`` is missing, empty or of ``kind`` (a key of
    :data:`OUTPUT_KINDS`) by its first bytes: another kind of file is never replaced, even with ``--overwrite``."""
    if kind not in OUTPUT_KINDS:
        raise ValueError(f"unknown output kind {kind!r}: one of {', '.join(OUTPUT_KINDS)}")
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
        return
    except OSError as exc:
        raise ValueError(f"{what}: cannot read '{path}' to check what it holds: {exc.strerror or exc}") from None
    desc, test = OUTPUT_KINDS[kind]
    if head and not test(head):
        raise ValueError(f"{what}: '{path}' exists and is not {desc} (its first bytes say another kind of file): "
                         f"refusing to replace it, with or without --overwrite; choose another output")


def check_output_file(path: PathLike, what: str, kind: str | None = None) -> Path:
    """``path``, or a ValueError naming ``what`` (e.g. ``--out``) unless it can be written: not a folder, no file
    among its folders, its folder exists and is writable, a file there is of ``kind`` (:func:`check_output_kind`)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what}: '{path}' is a folder, not a file")
    if kind is not None:
        check_output_kind(path, kind, what)
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{what}: '{path}' is not writable")
    parent = Path(os.path.abspath(path)).parent
    probe = parent
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise ValueError(f"{what}: '{probe}' (in the path of '{path}') is a file, not a folder")
    if probe != parent:
        raise ValueError(f"{what}: folder does not exist: '{parent}'")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"{what}: folder is not writable: '{parent}'")
    return path


# ---------------------------------------------------------------------------------------------- lock
def lock_path(output: PathLike) -> Path:
    """The lock file of an output: ``<output>.lock`` beside it."""
    output = Path(output)
    return output.with_name(output.name + ".lock")


def _holder_text() -> str:
    cmd = " ".join(sys.argv) if sys.argv and sys.argv[0] else sys.executable
    return f"pid {os.getpid()} on {socket.gethostname()}: {cmd}"


class OutputLock:
    """The one-writer lock of ``output``: ``flock(LOCK_EX | LOCK_NB)`` on ``<output>.lock`` beside its target.

    ``acquire()`` raises :class:`OutputLocked` naming the holder (pid, host, command: written into the lock
    file) when another process holds it. Within one process it is shared (a count); the last ``release()``
    removes the file and unlocks it. An acquirer re-checks that the file it locked is still the one at the
    path (a releaser may have removed it) and tries again otherwise. A killed holder leaves the file
    unlocked: the next writer goes ahead. A context manager, or ``acquire`` / ``release``.
    """

    _held: dict[str, list[int]] = {}  # lock file (real path) -> [descriptor, holders] of this process
    _guard = threading.Lock()

    def __init__(self, output: PathLike) -> None:
        self.output = resolve_output(output)  # a symbolic link: its target is what is written
        self.path = lock_path(self.output)
        self._key: str | None = None

    @property
    def held(self) -> bool:
        return self._key is not None

    def acquire(self) -> OutputLock:
        if self._key is not None:
            raise RuntimeError(f"'{self.path}' is already held by this object")
        key = os.path.realpath(self.path)
        with OutputLock._guard:
            entry = OutputLock._held.get(key)
            if entry is not None:
                entry[1] += 1
            else:
                OutputLock._held[key] = [self._lock_file(), 1]
        self._key = key
        return self

    def _lock_file(self) -> int:
        import fcntl

        for _ in range(100):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise (storage_error(exc, self.path) or exc) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    os.close(fd)
                    raise
                try:
                    holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "another process"
                finally:
                    os.close(fd)
                raise OutputLocked(f"'{self.output}' is being written by another process ({holder}; lock "
                                   f"'{self.path}'): wait for it to finish, or choose another output") from None
            try:  # the file we locked must still be the one at the path
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            try:
                data = (_holder_text() + "\n").encode()
                os.ftruncate(fd, 0)
                os.pwrite(fd, data, 0)
            except OSError:
                pass  # the name of the holder is a courtesy; the lock holds without it
            return fd
        raise RuntimeError(f"could not lock '{self.path}' (it keeps being replaced)")

    def release(self) -> None:
        if self._key is None:
            return
        key, self._key = self._key, None
        with OutputLock._guard:
            entry = OutputLock._held.get(key)
            if entry is None:
                return
            entry[1] -= 1
            if entry[1] > 0:
                return
            del OutputLock._held[key]
            with contextlib.suppress(OSError):
                os.unlink(key)
            os.close(entry[0])  # closing the descriptor releases the flock

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self) -> None:  # a lock object dropped without release()
        with contextlib.suppress(Exception):  # interpreter shutdown
            self.release()


__all__ = ["StorageError", "OutputLocked", "OutputLock", "lock_path", "fsync_dir", "replace_durably",
           "temp_name", "umask_mode", "resolve_output", "write_atomically", "check_room", "storage_error", "same_file", "check_output_file",
           "check_output_kind", "OUTPUT_KINDS", "NO_SPACE_ERRNOS", "DENIED_ERRNOS"]
