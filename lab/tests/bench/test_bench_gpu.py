"""``python -m lightgluestick_lab.bench gpu``: refuses without CUDA (exit 2, one line); ``--smoke`` runs on a CPU."""

from __future__ import annotations

import pytest
import torch

from lightgluestick_lab.bench import gpu


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_refuses_without_cuda(capsys):
    assert gpu.main([]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no CUDA device" in err and "--smoke" in err


def test_cpu_needs_smoke(capsys):
    assert gpu.main(["--device", "cpu"]) == 2
    assert "--smoke" in capsys.readouterr().err


def test_smoke_on_cpu_prints_the_table(capsys):
    assert gpu.main(["--device", "cpu", "--smoke", "--precisions", "fp32,bf16"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| 64 + 12 |")]
    assert [r.split("|")[3].strip() for r in rows] == ["fp32", "bf16"]
    for r in rows:  # eager and LightGlue timed, compile skipped in smoke mode
        cells = [c.strip() for c in r.split("|")[1:-1]]
        assert float(cells[3]) > 0 and cells[4] == "skipped" and float(cells[5]) > 0
    assert "Full pipeline on the demo pair" in out
    pipe = [line for line in out.splitlines() if line.startswith("| fp32 |")]
    assert len(pipe) == 1 and float(pipe[0].split("|")[-4].strip()) > 0  # total ms


def test_budget_skips_once_spent(capsys):
    assert gpu.main(["--device", "cpu", "--smoke", "--precisions", "fp32", "--max-seconds", "1e-9",
                     "--no-pipeline"]) == 0
    out = capsys.readouterr().out
    assert "skipped by --max-seconds" in out and "| 64 + 12 | " in out and "| skipped | skipped | skipped |" in out
