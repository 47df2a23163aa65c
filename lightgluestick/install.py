"""Which installed distribution provides the imported ``lightgluestick`` package.

The official LightGlueStick package installs under the same import name, ``lightgluestick``: two
distributions that both claim it write the same files, and whichever was installed last wins file by
file. :func:`version_report` (``lightgluestick --version``) names the owner of the imported package and
warns when more than one distribution claims the name.
"""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

__all__ = ["claiming_distributions", "owning_distribution", "version_report"]

IMPORT_NAME = "lightgluestick"


def claiming_distributions(name: str = IMPORT_NAME) -> list[str]:
    """The installed distributions that claim the top-level import name ``name`` (sorted, unique)."""
    return sorted(set(importlib.metadata.packages_distributions().get(name, [])))


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def owning_distribution(package_dir: Path, claims: list[str], name: str = IMPORT_NAME) -> str | None:
    """The distribution among ``claims`` whose recorded files hold ``package_dir/__init__.py``; with a single
    claim (e.g. an editable install, which records no package files), that one; else None."""
    init = (package_dir / "__init__.py").resolve()
    for dist_name in claims:
        try:
            dist = importlib.metadata.distribution(dist_name)
        except importlib.metadata.PackageNotFoundError:
            continue
        for f in dist.files or []:
            if str(f).replace("\\", "/") == f"{name}/__init__.py" and Path(str(dist.locate_file(f))).resolve() == init:
                return dist_name
    return claims[0] if len(claims) == 1 else None


def version_report() -> tuple[str, str | None]:
    """``(version line, warning or None)`` for ``lightgluestick --version``.

    The line names the package version, where it was imported from and the distribution that owns it;
    the warning names every distribution when more than one claims the import name."""
    from . import __version__

    package_dir = Path(__file__).resolve().parent  # this module sits in the package folder
    claims = claiming_distributions()
    owner = owning_distribution(package_dir, claims)
    if owner is None:
        origin = "not installed as a distribution" if not claims else "owner unknown"
    else:
        origin = f"distribution {owner} {_version(owner) or '(version unknown)'}"
    line = f"lightgluestick {__version__} ({origin}; package at {package_dir})"
    warning = None
    if len(claims) > 1:
        listed = ", ".join(f"{d} {_version(d) or '?'}" for d in claims)
        warning = (f"warning: {len(claims)} installed distributions claim the import name 'lightgluestick' ({listed}); "
                   "they write the same files, so one overwrites the other: keep one per environment "
                   "(pip uninstall them all, then install the one you want)")
    return line, warning
