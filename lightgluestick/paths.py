"""Default locations of shared data. No path of any machine is hard-coded: the data root
is ``$LIGHTGLUESTICK_DATA`` or ``../shared/data`` relative to the current directory (the repo root)."""

from __future__ import annotations

import os
from pathlib import Path


def data_root() -> Path:
    """Root folder of the datasets (``$LIGHTGLUESTICK_DATA``, default ``../shared/data``)."""
    return Path(os.environ.get("LIGHTGLUESTICK_DATA", os.path.join("..", "shared", "data")))


def shared_root() -> Path:
    """Root of the shared folder (``$LIGHTGLUESTICK_SHARED``, default ``../shared``)."""
    return Path(os.environ.get("LIGHTGLUESTICK_SHARED", os.path.join("..", "shared")))


#: Folder of the files shipped inside the package (the demo pair and its licence).
ASSETS = Path(__file__).resolve().parent / "assets"

#: The example pair of ``lightgluestick demo`` (Apache-2.0, see ``assets/README.md``).
DEMO_PAIR = (ASSETS / "DSC_0410.JPG", ASSETS / "DSC_0411.JPG")


def fsync_dir(folder: "os.PathLike[str] | str") -> None:
    """Make a rename inside ``folder`` durable (fsync of the directory; a no-op where the platform
    cannot open a directory, e.g. Windows, where the rename is still atomic)."""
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


def replace_durably(tmp: "os.PathLike[str] | str", final: "os.PathLike[str] | str") -> None:
    """Crash-safe publication of a finished file: fsync ``tmp``, rename it onto ``final`` (atomic),
    fsync the folder. After a kill at any moment ``final`` is either the old file or the whole new one."""
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, final)
    fsync_dir(Path(final).resolve().parent)
