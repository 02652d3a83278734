"""The recorded command reads as a user re-types it."""

from __future__ import annotations

import pytest

from ctp.provenance import command_line, provenance


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["/work/wt/src/ctp/__main__.py", "evaluate", "run"], "python -m ctp evaluate run"),
        ([".venv/bin/ctp", "train", "--out", "a b"], "ctp train --out 'a b'"),
        (["benchmarks/maze2d.py", "--mazes", "umaze"], "benchmarks/maze2d.py --mazes umaze"),
        (["/elsewhere/__main__.py", "x"], "/elsewhere/__main__.py x"),  # another package's
    ],
)
def test_the_command_names_the_program_as_typed(argv, expected, monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert command_line(argv) == expected


def test_a_module_run_under_torchrun_names_its_processes(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    argv = ["/work/wt/src/ctp/__main__.py", "evaluate", "run"]
    assert command_line(argv) == "torchrun --nproc_per_node=2 -m ctp evaluate run"


def test_provenance_records_the_running_command(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    monkeypatch.setattr("sys.argv", ["/tmp/x/src/ctp/__main__.py", "evaluate", "--episodes", "3"])
    assert provenance()["command"] == "python -m ctp evaluate --episodes 3"
