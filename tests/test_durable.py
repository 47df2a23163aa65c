"""Durable outputs (``lightgluestick.durable``): the one-writer lock of an output and the translation of a
full disk into a ``StorageError`` that names the path."""

from __future__ import annotations

import os


def test_lock_is_shared_within_a_process_and_removed_by_the_last_holder(tmp_path):
    from lightgluestick.durable import OutputLock, lock_path

    out = tmp_path / "x.h5"
    with OutputLock(out):
        assert lock_path(out).read_text().startswith(f"pid {os.getpid()} on ")
        with OutputLock(out):  # a second holder of this process shares it
            pass
        assert lock_path(out).is_file()
    assert not lock_path(out).exists()


def test_storage_error_translation():
    import errno

    from lightgluestick.durable import StorageError, storage_error

    e = storage_error(OSError(errno.ENOSPC, "No space left on device"), "/x/out.h5")
    assert isinstance(e, StorageError) and isinstance(e, ValueError) and "'/x/out.h5'" in str(e)
    hdf5 = OSError("Can't synchronously write data (file write failed: time = now, filename = 'p.h5', "
                   "file descriptor = 5, errno = 28, error message = 'No space left on device')")
    assert "No space left on device" in str(storage_error(hdf5, "p.h5"))
    assert storage_error(OSError(errno.ENOENT, "missing"), "p") is None
    assert storage_error(RuntimeError("database or disk is full"), "d.db") is not None
