"""Image names and pairs of an image collection, in hloc's conventions.

* An image's **name** is its path relative to the images folder, with ``'/'`` separators
  (``"sub/dir/0001.jpg"``); in ``features.h5`` it is the group path (nested groups for each ``'/'``).
* An **image list** (``--image-list``) has one name per line; empty lines and lines starting with ``#`` are
  skipped. A line is the name whole (spaces included), except an hloc query list's row, a name followed by
  a camera model and its numbers (``q.jpg SIMPLE_RADIAL 640 480 500 320 240 0.1``), whose first field is read.
* A **pairs file** has ``name0 name1`` per line, or ``name0<TAB>name1`` when the names hold spaces; blank lines
  and ``#`` lines are skipped, a superset of hloc's ``pairs-*.txt`` format, whose own parser takes no comments.
  One that names no pair (empty, only comments) is refused.
* A pair's group in ``matches.h5`` is :func:`names_to_pair`: hloc's ``names_to_pair``, i.e. each name with
  its ``'/'`` replaced by ``'-'``, joined by ``'/'``: the nested groups ``name0`` then ``name1``
  (``"sub/a.jpg", "b.jpg"`` -> ``"sub-a.jpg/b.jpg"``). Readers look a pair up in both orders, as hloc's
  ``find_pair`` does; the real names are also stored as the group's attributes ``name0`` and ``name1``.
"""

from __future__ import annotations

import errno
import os
import re
import stat
from collections.abc import Iterable, Sequence
from pathlib import Path, PurePosixPath

PathLike = str | os.PathLike

#: File name endings ``extract`` takes from a folder when no image list is given (any letter case).
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".pbm", ".jp2")

_SEQUENTIAL = re.compile(r"sequential:(\d+)")


def names_to_pair(name0: str, name1: str) -> str:
    """hloc's pair key: ``name0`` and ``name1`` with ``'/'`` -> ``'-'``, joined by ``'/'``."""
    return f"{name0.replace('/', '-')}/{name1.replace('/', '-')}"


def describe_names(names: Sequence[str], limit: int = 5) -> str:
    """``'a', 'b', 'c' (and 7 more)``: the first few names and the count of the rest."""
    shown = ", ".join(repr(n) for n in names[:limit])  # a newline in a name is shown escaped
    return shown + (f" (and {len(names) - limit} more)" if len(names) > limit else "")


def _read_lines(path: Path, what: str) -> list[tuple[int, str]]:
    if not path.is_file():
        raise ValueError(f"{what} not found: '{path}'" if not path.exists() else f"{what} '{path}' is not a file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read {what} '{path}': {exc}") from None
    rows = []
    for k, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            rows.append((k, s))
    return rows


_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _list_entry(line: str) -> str:
    """The image name of an image-list line: the line, or its first field when the rest is a camera model
    (capitals, digits, underscores) and numbers, as in hloc's query lists with intrinsics."""
    fields = line.split()
    rest = fields[1:]
    if len(rest) >= 2 and re.fullmatch(r"[A-Z][A-Z0-9_]*", rest[0]) and all(_NUMBER.fullmatch(f) for f in rest[1:]):
        return fields[0]
    return line


def _check_name(name: str, where: str) -> str:
    if name.startswith("/") or re.match(r"^[A-Za-z]:[\\/]", name):
        raise ValueError(f"{where}: image names are relative to the images folder, got the absolute path '{name}'")
    parts = PurePosixPath(name).parts
    if ".." in parts:
        raise ValueError(f"{where}: image name '{name}' leaves the images folder ('..')")
    return str(PurePosixPath(*parts)) if parts else name


def scan_images(root: PathLike) -> tuple[list[str], dict[str, str]]:
    """``(names, ignored)``: the names of the image files under ``root`` (recursively; endings
    :data:`IMAGE_EXTENSIONS`, any case), sorted, and ``{name: why}`` of the entries with such an ending that
    are not image files (a folder, a symbolic link that loops or leads nowhere, a special file)."""
    root = Path(root)
    names: list[str] = []
    ignored: dict[str, str] = {}
    for p in root.rglob("*"):
        if p.suffix.lower() not in IMAGE_EXTENSIONS:
            continue
        name = p.relative_to(root).as_posix()
        try:
            st = p.stat()
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                ignored[name] = "a symbolic link that loops"
            elif p.is_symlink():
                ignored[name] = "a symbolic link to nothing"
            else:
                ignored[name] = f"cannot be read ({exc.strerror or exc})"
            continue
        if stat.S_ISREG(st.st_mode):
            names.append(name)
        elif stat.S_ISDIR(st.st_mode):
            ignored[name] = "a folder, not an image file"
        else:
            ignored[name] = "not a regular file"
    return sorted(names), dict(sorted(ignored.items()))


def list_images(root: PathLike) -> list[str]:
    """Names of the image files under ``root`` (recursively; endings :data:`IMAGE_EXTENSIONS`), sorted."""
    return scan_images(root)[0]


def image_names(root: PathLike, image_list: PathLike | None = None) -> tuple[list[str], dict[str, str]]:
    """``(names, ignored)`` of a collection: the names of ``image_list`` (each checked to be a file under
    ``root``), else every image file under ``root`` with the entries :func:`scan_images` passed over.
    A ValueError names what is wrong: no image at all, or listed names that are not files."""
    root = Path(root)
    if image_list is None:
        names, ignored = scan_images(root)
        if not names:
            extra = f"; passed over: {describe_names([f'{n} ({why})' for n, why in ignored.items()])}" if ignored else ""
            raise ValueError(f"no image files in '{root}' or its subfolders (names ending in "
                             f"{', '.join(IMAGE_EXTENSIONS)}, any case){extra}")
        return names, ignored
    names = read_image_list(image_list)
    missing = [n for n in names if not (root / n).is_file()]
    if missing:
        raise ValueError(f"image list '{image_list}' names {len(missing)} file(s) not in '{root}': "
                         f"{describe_names(missing)}")
    return names, {}


def read_image_list(path: PathLike) -> list[str]:
    """Names of an image list file (first field of each non-comment line), duplicates dropped, order kept."""
    path = Path(path)
    seen: dict[str, None] = {}
    for k, line in _read_lines(path, "image list"):
        seen.setdefault(_check_name(_list_entry(line), f"'{path}' line {k}"), None)
    if not seen:
        raise ValueError(f"image list '{path}' names no image")
    return list(seen)


def read_pairs(path: PathLike) -> list[tuple[str, str]]:
    """The ``name0 name1`` (or ``name0<TAB>name1``) rows of a pairs file, in file order (a ValueError names
    a malformed line, shown whole)."""
    path = Path(path)
    pairs = []
    for k, line in _read_lines(path, "pairs file"):
        fields = [f.strip() for f in line.split("\t")] if "\t" in line else line.split()
        if len(fields) != 2 or not all(fields):
            raise ValueError(f"pairs file '{path}' line {k}: expected 'name0 name1' (names with spaces: "
                             f"separated by a tab), got {line!r}")
        where = f"'{path}' line {k}"
        pairs.append((_check_name(fields[0], where), _check_name(fields[1], where)))
    if not pairs:
        raise ValueError(f"pairs file '{path}' names no pair (it is empty or holds only comments)")
    return pairs


def exhaustive_pairs(names: Iterable[str]) -> list[tuple[str, str]]:
    """Every pair ``(a, b)`` with ``a < b`` in sorted name order."""
    s = sorted(set(names))
    return [(s[i], s[j]) for i in range(len(s)) for j in range(i + 1, len(s))]


def sequential_pairs(names: Iterable[str], n: int) -> list[tuple[str, str]]:
    """Each image with its next ``n`` images in sorted name order (video frames, ordered captures)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"sequential:N needs N >= 1, got {n!r}")
    s = sorted(set(names))
    return [(s[i], s[j]) for i in range(len(s)) for j in range(i + 1, min(i + 1 + n, len(s)))]


def pairs_from_spec(spec: PathLike, names: Iterable[str]) -> list[tuple[str, str]]:
    """``exhaustive``, ``sequential:N`` (over ``names``) or the path of a pairs file.

    The keywords win over a file of the same name (write ``./exhaustive`` for such a file)."""
    text = os.fspath(spec)
    if text == "exhaustive":
        return exhaustive_pairs(names)
    if text.startswith("sequential:"):
        m = _SEQUENTIAL.fullmatch(text)
        if m is None or int(m.group(1)) < 1:
            raise ValueError(f"--pairs {text!r}: expected sequential:N with an integer N >= 1")
        return sequential_pairs(names, int(m.group(1)))
    return read_pairs(text)


def unique_pairs(pairs: Iterable[tuple[str, str]]) -> list[tuple[str, str]]:
    """Pairs without repeats: the first of ``(a, b)``, ``(a, b)`` again or ``(b, a)`` is kept (hloc's rule)."""
    seen = set()
    out = []
    for a, b in pairs:
        if (a, b) in seen or (b, a) in seen:
            continue
        seen.add((a, b))
        out.append((a, b))
    return out


__all__ = ["IMAGE_EXTENSIONS", "names_to_pair", "describe_names", "scan_images", "list_images", "image_names", "read_image_list", "read_pairs",
           "exhaustive_pairs", "sequential_pairs", "pairs_from_spec", "unique_pairs"]
