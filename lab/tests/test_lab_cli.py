"""The lab's commands in the one ``lightgluestick`` command line (the ``lightgluestick.commands`` entry points)."""

from __future__ import annotations

import argparse

import pytest

from lightgluestick.cli import build_parser, commands, main
from lightgluestick_lab.cli import commands as lab_rows


def test_the_lab_rows_reach_the_product_cli():
    rows = {(g, n) for g, n, _, _ in commands()}
    assert {(g, n) for g, n, _, _ in lab_rows()} <= rows
    assert ("train", "fit") in rows and ("eval", "suite") in rows


def _parser(group: str, name: str) -> argparse.ArgumentParser:
    parser = build_parser([group, name])
    for word in (group, name):
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[word]
    return parser


def test_every_lab_command_help_shows_defaults(capsys):
    """Each lab command's --help exits 0 and shows a default wherever an optional option has one."""
    for group, name, _, _ in lab_rows():
        with pytest.raises(SystemExit) as e:
            main([group, name, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        assert e.value.code == 0, (group, name)
        assert out.startswith(f"usage: lightgluestick {group} {name} "), (group, name, out[:80])
        shown = [a for a in _parser(group, name)._actions if a.option_strings and not a.required
                 and a.default not in (None, argparse.SUPPRESS) and a.help != argparse.SUPPRESS]
        assert "(default: " in out or not shown, (group, name)


def test_eval_and_train_help_list_their_tasks(capsys):
    for cmd, words in (("eval", ("homography", "pose", "suite")), ("train", ("export", "fit"))):
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        out = capsys.readouterr().out
        assert e.value.code == 0 and all(w in out for w in words) and "unrecognized" not in out



def test_eval_suite_help_shows_its_defaults(capsys):
    from lightgluestick_lab.eval import suite

    with pytest.raises(SystemExit):
        main(["eval", "suite", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert f"(default: {suite.DEFAULT_N_PAIRS})" in out and "(default: 2)" in out  # --n-pairs, --threads


def test_eval_help_takes_frontend_defaults_from_the_config(capsys):
    from lightgluestick.frontend import FrontendConfig

    d = FrontendConfig()
    for task in ("homography", "pose"):
        with pytest.raises(SystemExit):
            main(["eval", task, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        assert f"keypoints per image: -1 no limit, 0 none (junctions only) (default: {d.max_keypoints})" in out
        assert f"segments per image: -1 no limit, 0 none (points only) (default: {d.max_lines})" in out
