"""Running the ``lightgluestick`` command in tests: in this process (exit code and captured streams) or as
``python -m lightgluestick`` in a subprocess, optionally under a file-size limit that acts as a full disk."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

from lightgluestick.cli import main

REPO = Path(__file__).resolve().parents[1]


def main_err(args, capsys):
    """``main(args)`` (paths as strings): the exit code and what went to stderr."""
    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    return code, err


def main_out_err(args, capsys):
    """``main(args)`` (paths as strings): the exit code, stdout and stderr."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def subprocess_env():
    """The environment of a subprocess: one thread, this checkout first on ``PYTHONPATH``."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_module(args, limit_bytes=None, **kw):
    """``python -m lightgluestick ARGS`` in a subprocess; ``limit_bytes``: a file-size limit (a full disk)."""
    def full_disk():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run([sys.executable, "-m", "lightgluestick"] + [str(a) for a in args], env=subprocess_env(),
                          capture_output=True, text=True, timeout=300,
                          preexec_fn=full_disk if limit_bytes is not None else None, **kw)
