"""The plan check's report: rows from the per-check files, teacher snapshots, false alarms."""

from __future__ import annotations

import json

import pytest


@pytest.fixture
def plans(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("maze2d_plans.py")
    monkeypatch.setattr(module, "OUT", tmp_path / "maze2d-plans")
    monkeypatch.setattr(module, "REPORT", tmp_path / "maze2d-plans.md")
    monkeypatch.setattr(module, "FIGURE", tmp_path / "maze2d-plans.png")
    return module


def _check(run: str, sampler: str, steps: int, valid: float, **extra) -> dict:
    return {
        "run": run,
        "env": "maze2d-medium-v1",
        "sampler": sampler,
        "steps": steps,
        "nfe_per_decision": steps if sampler == "ctm" else 2 * steps - 1,
        "candidates": 50,
        "starts": 60,
        "goal_inpainted": True,
        "state_in_wall": 0.05,
        "plan_in_wall": 0.6,
        "plan_crosses_wall": 0.7,
        "chosen_crosses_wall": 1 - valid,
        "chosen_first_jump_crosses_wall": 0.1,
        "chosen_reaches_goal": 1.0,
        "chosen_valid": valid,
        "chosen_first_goal_index": 12.0 if valid else None,
        "git_commit": "abc",
        "device": "CPU",
        "date": "2026-12-15T00:00:00+00:00",
        "command": "benchmarks/maze2d_plans.py",
        **extra,
    }


def test_report_lists_checks_in_plan_order_with_snapshots_and_false_alarms(plans):
    run = "maze2d-medium-v1-goal_inpainting"
    for name, obj in {
        f"{run}-diffusion-20": _check(run, "diffusion", 20, 0.28),
        f"{run}-ctm-1": _check(
            run,
            "ctm",
            1,
            0.32,
            plan_blocked=0.8,
            chosen_blocked=0.75,
            chosen_first_jump_blocked=0.2,
        ),
        f"{run}-diffusion-2": _check(run, "diffusion", 2, 0.0),
        f"{run}-teacher30000-snapshot5000-diffusion-20": _check(
            f"{run}-teacher30000", "diffusion", 20, 0.2, teacher_steps=5000, heads_from=run
        ),
        "maze2d-medium-v1-dataset-chords": {
            "env": "maze2d-medium-v1",
            "windows": 1000,
            "crossing": 0.0,
            "git_commit": "abc",
            "device": "CPU",
            "date": "2026-12-15T00:00:00+00:00",
        },
    }.items():
        plans._write_json(plans.OUT / f"{name}.json", obj)
    plans.write_report()
    md = plans.REPORT.read_text()
    rows = [line for line in md.splitlines() if line.startswith(f"| {run} |")]
    assert [row.split(" | ")[1] for row in rows] == [
        "CTP 1",
        "diffusion (Heun) 2",
        "diffusion (Heun) 20",
    ]
    assert rows[0].endswith("| 5 % | 70 % | 68 % | 10 % | 80 % | 75 % | 20 % | 32 % | 12 |")
    assert rows[1].endswith("| 10 % | – | – | – | 0 % | – |")  # checked before blocked; none valid
    assert f"| {run}-teacher30000 | 5000 | diffusion 20 | 70 % | 80 % | 10 % | 20 % | {run} |" in md
    assert "| maze2d-medium-v1 | 1000 | 0 % |" in md
    assert "Commits: abc. Machines: CPU. Dates: 2026-12-15 to 2026-12-15." in md
    assert plans.FIGURE.stat().st_size > 0
    assert json.loads((plans.OUT / f"{run}-ctm-1.json").read_text())["chosen_valid"] == 0.32
