"""benchmarks/maze2d_hold.py end to end on a tiny run: rows, provenance, report."""

from __future__ import annotations

import json
import sys

import pytest

from ctp.training.train import train
from helpers import tiny_config


@pytest.fixture
def bench(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("maze2d_hold.py")
    monkeypatch.setattr(module, "OUT", tmp_path / "maze2d-hold")
    monkeypatch.setattr(module, "REPORT", tmp_path / "maze2d-hold.md")
    monkeypatch.setattr(module, "CHECKPOINTS", tmp_path / "checkpoints")
    return module


def test_hold_rows_and_report(bench, tmp_path, umaze_dataset):
    run = "maze2d-umaze-v1-tiny"
    train(tiny_config(3), umaze_dataset, tmp_path / "checkpoints" / run, progress=False)
    result = bench.measure("maze2d-umaze-v1", [run], starts=2, steps=3)
    labels = [bench.ALONE, *(bench._setting(*s) for s in bench.SETTINGS)]
    assert list(result["rows"][run]) == labels
    assert labels[1:] == [
        "planner, CTP 1 step, N = 50",
        "planner, CTP 1 step, N = 1",
        "planner, diffusion K = 1, N = 50",
    ]
    alone, *planned = result["rows"][run].values()
    assert "chosen_next_distance" not in alone
    assert all(r["nearest_next_distance"] <= r["candidate_next_distance"] for r in planned)
    assert {"git_commit", "device", "date", "command"} <= set(result)
    bench.OUT.mkdir()
    (bench.OUT / "maze2d-umaze-v1.json").write_text(json.dumps(result))
    bench.write_report()
    md = bench.REPORT.read_text()
    assert "## maze2d-umaze-v1" in md and "2 starts, 3 steps;" in md
    assert f"| `{run}` | {bench.ALONE} | " in md and f"| `{run}` | {labels[1]} | " in md


def test_refuses_a_run_of_another_maze_or_not_trained(bench, monkeypatch, capsys):
    for runs, message in (
        (["maze2d-large-v1-x"], "run maze2d-large-v1-x is not a maze2d-umaze-v1 run"),
        (["maze2d-umaze-v1-none"], "maze2d-umaze-v1-none is not a trained run folder"),
    ):
        monkeypatch.setattr(sys, "argv", ["maze2d_hold.py", "--maze", "umaze", "--runs", *runs])
        with pytest.raises(SystemExit) as exc:
            bench.main()
        assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not bench.REPORT.exists()
