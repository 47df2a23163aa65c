"""docs/reference.md holds every section the code cites; citations resolve inside the repository.

Comments and docstrings cite facts as ``docs/reference.md §N.N`` (a bare ``§N.N`` means the same
document) and the official code through the aliases of its "Sources" table (``LGS #L32-44``).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "docs" / "reference.md"
SCANNED = ("lightgluestick", "tests", "lab")
SUFFIXES = {".py", ".md", ".yaml", ".yml", ".txt", ".toml", ".cfg"}

# Files another branch is splitting; they still cite the project's internal notes outside the
# repository. The lead empties this tuple after merging that branch, and then they are checked too.
NOT_YET_REWRITTEN: tuple[str, ...] = ()  # files still citing ../shared/docs (none left)

_SECTION = re.compile(r"§(\d+(?:\.\d+)?)")
_EXPLICIT = re.compile(r"docs/reference\.md`*\s*§(\d+(?:\.\d+)?)")
_HEADING = re.compile(r"^#{2,6}\s+§(\d+(?:\.\d+)?)\b", re.M)
# an upper-case alias in front of a line reference or a source file: ``LGS #L57``, ``GF ``eval/utils.py``
_ALIAS_USE = re.compile(r"\b([A-Z]{2,5})\b[ `]+(?:matcher\s+`*)?(?:#L\d|[\w./+-]+\.(?:py|cc|h|cpp|yaml)\b)")
_LEGEND_ROW = re.compile(r"^\| ([A-Z]{2,5}) \| .*?\b([0-9a-f]{40})\b", re.M)
_LINK = re.compile(r"https://github\.com/([\w.-]+/[\w.-]+)/(?:blob|tree)/([0-9a-f]+)")
# the internal notes' location, spelled in two pieces so that this file does not cite it itself
_OUTSIDE = ("shared/" + "docs", "reference" + "_facts")


def _files() -> Iterator[tuple[str, str]]:
    for top in SCANNED:
        for p in sorted((ROOT / top).rglob("*")):
            if p.is_file() and p.suffix in SUFFIXES and "__pycache__" not in p.parts:
                yield p.relative_to(ROOT).as_posix(), p.read_text(encoding="utf-8")


def _reference() -> str:
    return REFERENCE.read_text(encoding="utf-8")


def _sections() -> set[str]:
    return set(_HEADING.findall(_reference()))


def _legend() -> dict[str, str]:
    """alias -> 40-digit commit, from the "Sources and citation aliases" table."""
    return dict(_LEGEND_ROW.findall(_reference()))


def test_sections_are_headings_without_duplicates() -> None:
    found = _HEADING.findall(_reference())
    repeated = {s for s in found if found.count(s) > 1}
    assert repeated <= {"1"}, repeated  # "§1 addenda" is the one heading that repeats a number
    assert all(s.split(".")[0] in found for s in found)  # every subsection sits under its chapter


def test_every_cited_section_exists() -> None:
    sections = _sections()
    missing: list[str] = []
    n_explicit = 0
    for rel, text in _files():
        n_explicit += len(_EXPLICIT.findall(text))
        for s in sorted(set(_SECTION.findall(text))):
            if s not in sections:
                missing.append(f"{rel}: §{s}")
    assert not missing, "cited but not a heading of docs/reference.md:\n" + "\n".join(missing)
    assert n_explicit > 50  # the code does cite it (guards against a regex that matches nothing)


def test_nothing_cites_outside_the_repository() -> None:
    me = Path(__file__).resolve().relative_to(ROOT).as_posix()
    bad = [f"{rel}:{i}: {line.strip()}"
           for rel, text in _files() if rel not in NOT_YET_REWRITTEN and rel != me
           for i, line in enumerate(text.splitlines(), 1) if any(o in line for o in _OUTSIDE)]
    assert not bad, "cite docs/reference.md instead:\n" + "\n".join(bad)


def test_files_that_cite_name_the_reference() -> None:
    """A reader meeting ``§5.1`` or ``LGS #L57`` in a file finds ``docs/reference.md`` named in it."""
    bad = [rel for rel, text in _files()
           if rel not in NOT_YET_REWRITTEN and (_SECTION.search(text) or _ALIAS_USE.search(text))
           and "docs/reference.md" not in text]
    assert not bad, bad


def test_aliases_are_in_the_legend_with_their_commit() -> None:
    legend = _legend()
    assert {"LGS", "GF", "LG", "GS", "HE", "TLSD"} <= set(legend), legend
    unknown = sorted({f"{rel}: {a}" for rel, text in _files() for a in _ALIAS_USE.findall(text)
                      if a not in legend})
    assert not unknown, "aliases missing from the Sources table of docs/reference.md:\n" + "\n".join(unknown)


def test_links_use_the_commits_of_the_table() -> None:
    text = _reference()
    commit_of = {}
    for row in re.findall(r"^\| [A-Z]{2,5} \| .*$", text, re.M):
        m = _LINK.search(row)
        if m:
            commit_of[m.group(1)] = m.group(2)
    assert len(commit_of) >= 6, commit_of
    links = _LINK.findall(text)
    wrong = sorted({f"{repo}@{c}" for repo, c in links if commit_of.get(repo) != c})
    assert not wrong, wrong
    assert len(links) > 50
