"""The `sfc` command: help, dispatch, and every subcommand's own --help."""
from __future__ import annotations

import os
import subprocess

import pytest
from conftest import ROOT

SFC = os.path.join(ROOT, "bin", "sfc")
from sfc_cli.main import SUBCOMMANDS  # noqa: E402


def sfc(*args, timeout=120):
    return subprocess.run([SFC, *args], capture_output=True, text=True, timeout=timeout)


def test_help_lists_every_subcommand():
    out = sfc("--help")
    assert out.returncode == 0, out.stderr
    for name in ("simulate", "generate", "train", "evaluate", "run", "replay", "analyze", "bench", "sweep"):
        assert name in out.stdout


def test_unknown_command_is_refused_with_a_message():
    out = sfc("frobnicate")
    assert out.returncode == 2
    assert "unknown command 'frobnicate'" in out.stderr


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_subcommand_help(name):
    out = sfc(name, "--help")
    assert out.returncode == 0, f"sfc {name} --help failed: {out.stderr[-2000:]}"
    assert "usage:" in out.stdout.lower()


def test_bench_lists_modules():
    out = sfc("bench", "--list")
    assert out.returncode == 0
    assert "sfc_bench.plant_sim" in out.stdout
    assert "sfc_bench.graph" in out.stdout       # the node graph's figures, realtime_factor_achieved too


def test_a_benchmark_that_cannot_be_imported_fails_loudly(monkeypatch, capsys):
    """A registered benchmark whose module does not import is a failure (exit 1), not a skip."""
    from sfc_bench import runner

    monkeypatch.setattr(runner, "MODULES", ("sfc_bench.no_such_benchmark",))
    assert runner.main(["--no-results"]) == 1
    assert "# sfc_bench.no_such_benchmark: FAILED: cannot import it" in capsys.readouterr().out
