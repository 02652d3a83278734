"""benchmarks/maze2d_endings.py: episodes counted by where they end, on hand-made final states,
and the committed evaluation found and compared."""

from __future__ import annotations

import json
import sys

import pytest

RUN = "maze2d-umaze-v1-goal_inpainting"
# U-Maze rows "#####", "#GOO#", "###O#", "#OOO#", "#####"; the goal (1, 1).
FINAL = [[1.0, 1.1, 0.0, 0.0], [1.0, 2.2, 0.3, 0.4], [3.0, 1.0, 0.0, 0.0], [2.9, 1.2, 0.0, 0.0]]


def _evaluation(scores, finals, firsts, **extra) -> dict:
    return {
        "env": "maze2d-umaze-v1",
        "sampler": "ctm",
        "steps": 1,
        "candidates": 50,
        "seed": 0,
        "normalized_score": {"mean": sum(scores) / len(scores), "stderr": 1.0},
        "episode_scores": scores,
        "episode_first_reward_steps": firsts,
        "episode_final_states": finals,
        "command": "ctp evaluate ...",
        "git_commit": "0123456789abcdef",
        "device": "test CPU",
        "date": "2026-12-18T00:00:00+00:00",
        **extra,
    }


@pytest.fixture
def bench(tmp_path, monkeypatch, load_benchmark):
    module = load_benchmark("maze2d_endings.py")
    monkeypatch.setattr(module, "OUT", tmp_path / "maze2d-endings")
    monkeypatch.setattr(module, "REPORT", tmp_path / "maze2d-endings.md")
    monkeypatch.setattr(module, "EVALUATIONS", tmp_path / "maze2d")
    monkeypatch.setattr(sys.modules["maze2d"], "OUT", tmp_path / "maze2d")
    (tmp_path / "maze2d-endings").mkdir()
    (tmp_path / "maze2d").mkdir()
    return module


def test_episodes_are_counted_by_where_they_end(bench):
    r = _evaluation([150.0, 40.0, 0.0, 0.0, 10.0], [*FINAL, None], [3, 20, None, None, 7])
    e = bench.endings(r)
    assert (e["episodes"], e["without_final_state"]) == (4, 1)
    assert e["in_goal_disc"] == {"episodes": 1, "mean_score": 150.0}
    assert e["left_the_goal"] == {"episodes": 1, "mean_score": 40.0}
    assert e["never_arrived"] == {"episodes": 2, "mean_score": 0.0}
    first, second = e["outside_by_cell"]
    assert first["cell"] == [3, 1] and first["episodes"] == 2 and first["arrived_before"] == 0
    assert first["cells_from_goal"] == 6  # around the U: (1,2) (1,3) (2,3) (3,3) (3,2) (3,1)
    # wall_clearance of (3.0, 1.0) and (2.9, 1.2): 0.3 and 0.4 (the cells sit CENTER_OFFSET off)
    assert first["median_clearance"] == pytest.approx(0.35)
    assert second["cell"] == [1, 2] and second["cells_from_goal"] == 1
    assert second["arrived_before"] == 1 and second["median_speed"] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="no episode kept its final state"):
        bench.endings(_evaluation([1.0], [None], [None]))


def test_the_report_compares_with_the_committed_evaluation(bench, tmp_path):
    scores = [150.0, 40.0, 0.0, 0.0]
    committed = _evaluation([150.0, 41.0], [None, None], [3, 20])
    (tmp_path / "maze2d" / f"{RUN}-ctm-1.json").write_text(json.dumps(committed))
    r = _evaluation(scores, FINAL, [3, 20, None, None])
    (tmp_path / "maze2d-endings" / f"{RUN}-ctm-1.json").write_text(json.dumps(r))
    (tmp_path / "maze2d-endings" / f"{RUN}-diffusion-20-n1.json").write_text(
        json.dumps(r | {"sampler": "diffusion", "steps": 20, "candidates": 1})
    )
    kept = committed | {"episode_final_states": FINAL[:2], "steps": 2}  # read where it lies
    (tmp_path / "maze2d" / f"{RUN}-ctm-2.json").write_text(json.dumps(kept))
    bench.write_report()
    text = (tmp_path / "maze2d-endings.md").read_text()
    assert "## maze2d-umaze-v1, CTP 1 step, N = 50" in text
    assert "on 1 of the 2 episodes both ran" in text
    assert "## maze2d-umaze-v1, CTP 2 steps, N = 50" in text
    assert text.count("committed evaluation") == 2  # the reruns only, not the file in maze2d
    assert "## maze2d-umaze-v1, diffusion K = 20, N = 1" in text
    assert "no committed evaluation of this setting" in text
    assert "| (3, 1) | 6 | 2 | 0 | 0.0 | 0.35 | 0.00 |" in text
    assert "| outside it, having arrived before | 1 | 40.0 |" in text


def test_an_evaluation_without_final_states_is_one_line(bench, tmp_path, monkeypatch):
    old = _evaluation([1.0], [None], [None])
    del old["episode_final_states"]
    path = tmp_path / "maze2d-endings" / f"{RUN}-ctm-1.json"
    path.write_text(json.dumps(old))
    monkeypatch.setattr(sys, "argv", ["maze2d_endings.py"])
    with pytest.raises(SystemExit, match=rf"{path.name} keeps no final states"):
        bench.main()
    assert not (tmp_path / "maze2d-endings.md").exists()
    path.unlink()
    (tmp_path / "maze2d" / f"{RUN}-ctm-1.json").write_text(json.dumps(old))  # kept none: skipped
    with pytest.raises(SystemExit, match=r"no evaluation in .* kept its final states"):
        bench.main()
