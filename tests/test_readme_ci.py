"""`.ci/run` runs exactly the README's install and test commands (so what users are told is what CI checks)."""

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _bash_blocks(text: str, heading: str):
    sec = text.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", sec, re.S)]


def _normalise(cmd: str) -> str:
    return " ".join(w for w in cmd.split() if w != "-q")


def test_ci_runs_the_readme_commands():
    readme = (REPO / "README.md").read_text()
    ci = [_normalise(line) for line in (REPO / ".ci" / "run").read_text().splitlines()]
    install = _bash_blocks(readme, "Set up and run the demo")[0].splitlines()[-1]
    assert install.endswith(" && lightgluestick demo")
    install = install[: -len(" && lightgluestick demo")]
    assert _normalise(install) in ci, install
    test = _bash_blocks(readme, "Run the tests")[0]
    assert _normalise(test) in ci, test


def test_default_install_is_permissive_only():
    """The user's install line names no extra: pytlsd (AGPL) and the test tools come with the test command."""
    readme = (REPO / "README.md").read_text()
    install = _bash_blocks(readme, "Set up and run the demo")[0]
    assert "pytlsd" not in install and "[test" not in install
