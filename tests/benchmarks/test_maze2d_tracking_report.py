"""benchmarks/maze2d_tracking.py end to end on a tiny run: rows, replay check, report."""

from __future__ import annotations

import json
import shutil

import pytest

from ctp.training.train import train
from helpers import tiny_config


@pytest.fixture
def tracking(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("maze2d_tracking.py")
    monkeypatch.setattr(module, "OUT", tmp_path / "maze2d-tracking")
    monkeypatch.setattr(module, "REPORT", tmp_path / "maze2d-tracking.md")
    monkeypatch.setattr(module, "CHECKPOINTS", tmp_path / "checkpoints")
    return module


def test_tracking_rows_and_report(tracking, tmp_path, umaze_dataset):
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    shutil.copy(umaze_dataset, data_dir / "maze2d-umaze-v1.hdf5")
    run = "maze2d-umaze-v1-tiny"
    train(tiny_config(3), umaze_dataset, tmp_path / "checkpoints" / run, progress=False)
    result = tracking.measure("maze2d-umaze-v1", [run], data_dir, starts=3, steps=4)
    assert list(result["rows"]) == ["dataset actions (replay)", run]
    assert result["rows"]["dataset actions (replay)"]["none"]["final_error"] < 1e-5
    assert list(result["rows"][run]) == list(tracking.NOISE)
    assert result["rows"][run]["none"]["starts"] == 3
    assert {"git_commit", "device", "date", "command"} <= set(result)
    tracking.OUT.mkdir()
    (tracking.OUT / "maze2d-umaze-v1.json").write_text(json.dumps(result))
    tracking.write_report()
    md = tracking.REPORT.read_text()
    assert "## maze2d-umaze-v1" in md and "3 starts, 4 steps, M = 15" in md
    assert f"| {run} | pos 0.1, vel 0.5 |" in md
    assert "| dataset actions (replay) | none | 0.0000 | 0.0000 | 0 % |" in md
