"""The README's marked blocks: `.ci/run` runs exactly its install and test commands, and its Python quick
start runs as written on the demo pair."""

import re
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def _block(name: str) -> str:
    """The fenced code inside ``<!-- ci:NAME -->`` ... ``<!-- /ci:NAME -->`` (exactly one such block)."""
    found = re.findall(rf"<!-- ci:{name} -->\s*```\w*\n(.*?)```\s*<!-- /ci:{name} -->", README, re.S)
    assert len(found) == 1, f"README needs exactly one marked block ci:{name}, found {len(found)}"
    return found[0].strip()


def _normalise(cmd: str) -> str:
    return " ".join(w for w in cmd.split() if w != "-q")


def _ci_lines():
    return [_normalise(line) for line in (REPO / ".ci" / "run").read_text().splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def test_ci_runs_exactly_the_readme_install_and_test_commands():
    install = _block("install").splitlines()
    assert install[-1].endswith(" && lightgluestick demo")
    install_cmd = _normalise(install[-1][: -len(" && lightgluestick demo")])
    test_cmd = _normalise(_block("test"))
    assert "\n" not in _block("test"), "the test block is one command"
    ci = _ci_lines()
    assert install_cmd in ci, install_cmd
    assert test_cmd in ci, test_cmd
    assert ci.index(install_cmd) < ci.index(test_cmd)  # the install comes first, as in the README
    # nothing else installs or tests: every pip / pytest line of .ci/run is one of the two
    extra = [line for line in ci if not line.startswith("echo")
             and (("pip install" in line and "--upgrade pip" not in line) or "pytest" in line)]
    assert set(extra) == {install_cmd, test_cmd}, extra


def test_default_install_is_permissive_only():
    """The user's install names no extra: pytlsd (AGPL) and the test tools come with the test command."""
    install = _block("install")
    assert "pytlsd" not in install and "[" not in install


def test_quick_start_runs_on_the_demo_pair(tmp_path, monkeypatch):
    """The quick-start block, exactly as written, on the demo pair copied to the names it uses."""
    pytest.importorskip("cv2")
    from lightgluestick.paths import DEMO_PAIR

    code = _block("quickstart")
    for i, src in enumerate(DEMO_PAIR):
        shutil.copy(src, tmp_path / f"image{i}.jpg")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, "README.md:quickstart", "exec"), scope)
    r = scope["result"]
    assert len(scope["kpts0"]) == len(r.point_matches) > 50 and len(scope["segs0"]) == len(r.line_matches) > 5
    assert scope["info"]["success"] and scope["H"].shape == (3, 3)
    for name in ("lines", "line_matches", "point_matches", "inliers"):
        assert (tmp_path / "out" / f"{name}.png").stat().st_size > 1000, name
    assert (tmp_path / "matches.json").stat().st_size > 1000
    assert int((scope["matches0"] >= 0).sum()) > 50
