"""The lab's commands for the one ``lightgluestick`` command line.

:func:`commands` is registered in the ``lightgluestick.commands`` entry point group (``lab/pyproject.toml``);
:func:`lightgluestick.cli.commands` appends its rows. Each row is ``(group, name, module, help)`` with the
same meaning as there: ``module`` has ``add_arguments(parser)`` and ``run(args) -> int`` and is imported
only when its command is parsed.
"""

from __future__ import annotations


def commands() -> list:
    """The ``eval`` and ``train`` subcommands: ``(group, name, dotted module, help)``."""
    return [
        ("eval", "homography", "lightgluestick_lab.eval.homography", "point and line matching on a homography dataset"),
        ("eval", "pose", "lightgluestick_lab.eval.pose",
         "relative pose through a homography (dominant plane) on scannet_sample"),
        ("eval", "suite", "lightgluestick_lab.eval.suite", "no-regression suite: several matchers on several datasets"),
        ("train", "export", "lightgluestick_lab.train.export",
         "extract and label a fixed, seeded set of homography pairs into an HDF5 cache"),
        ("train", "fit", "lightgluestick_lab.train.fit",
         "train LightGlueStick on homography pairs (cached or online features)"),
        ("train", "export-trunk", "lightgluestick_lab.train.trunk",
         "store the node states entering the last layers of every cached pair (line-path training)"),
        ("train", "candidate", "lightgluestick_lab.train.candidate",
         "the trainable parameters of a line-path run as a small fp16 candidate file, or a candidate as weights"),
        ("train", "sitting", "lightgluestick_lab.train.sitting",
         "a line-path run that fits a wall-clock budget (step cost measured first), ending in a candidate file"),
        ("train", "calibrate", "lightgluestick_lab.train.calibrate",
         "choose the point and line match thresholds on validation pairs and store them in the checkpoint"),
    ]
