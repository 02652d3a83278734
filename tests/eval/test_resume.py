"""An evaluation stopped part-way resumes from its saved parts to the results of one whole run,
in one process or several, and refuses parts of another evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from ctp.cli import main
from ctp.envs.registry import TaskInfo
from ctp.errors import CTPError
from ctp.eval.resume import Progress, partial_dir, session_wall_seconds
from ctp.eval.workflow import evaluate_run
from helpers import free_port, install_short_umaze, join_env, short_umaze

UMAZE = "maze2d-umaze-v1"
STEPS = 30  # episode length of these tests
SEED = 27  # reset seeds 27..30: episodes 0 and 3 start inside the goal radius, so R > 0
EPISODES, ENVS = 4, 2  # two batches: a stop after the first leaves episodes 0 and 1 saved
PER_EPISODE = ("episode_returns", "episode_scores", "episode_lengths", "episode_successes")
WORLD = 2


@pytest.fixture
def short_task(install_task) -> TaskInfo:
    return install_task(short_umaze(STEPS))


class Stop(Exception):
    """Stands in for the kill that ends an evaluation part-way."""


def _evaluate(run: Path, out: Path, **kwargs) -> dict:
    settings = {"episodes": EPISODES, "num_envs": ENVS, "seed": SEED, "device": "cpu"}
    return evaluate_run(run, out=out, progress=False, **(settings | kwargs))[0]


def _stopped(run: Path, out: Path, monkeypatch, **kwargs) -> None:
    """An evaluation killed right after its first batch was saved."""
    save = Progress.save

    def save_then_stop(self, so_far):
        save(self, so_far)
        raise Stop

    with monkeypatch.context() as m:
        m.setattr(Progress, "save", save_then_stop)
        with pytest.raises(Stop):
            _evaluate(run, out, **kwargs)


def test_a_stopped_evaluation_resumes_to_the_results_of_a_whole_one(
    tmp_path, tiny_run, short_task, monkeypatch
):
    whole = _evaluate(tiny_run, tmp_path / "whole.json")
    assert not partial_dir(tmp_path / "whole.json").exists()  # removed once the results exist
    assert "parts" not in whole and whole["episode_returns"][0] > 0

    out = tmp_path / "eval.json"
    _stopped(tiny_run, out, monkeypatch)
    assert not out.exists() and out.with_suffix(".png").is_file()  # episode 0 ran in batch 1
    parts = list(partial_dir(out).glob("part-*.json"))
    assert len(parts) == 1
    assert json.loads(parts[0].read_text())["run"]["episodes"] == [0, 1]

    with pytest.raises(CTPError, match=r"eval\.json\.partial holds .* pass --resume"):
        _evaluate(tiny_run, out)
    assert parts[0].is_file()  # refusing to start again lost nothing

    resumed = _evaluate(tiny_run, out, resume=True)
    assert json.loads(out.read_text()) == resumed
    assert not partial_dir(out).exists()
    for key in PER_EPISODE:
        assert resumed[key] == whole[key], key
    assert resumed["normalized_score"] == whole["normalized_score"]
    assert [p["episodes"] for p in resumed["parts"]] == [2, 2]
    assert len({p["session"] for p in resumed["parts"]}) == 2
    assert resumed["wall_seconds"] == pytest.approx(
        sum(p["wall_seconds"] for p in resumed["parts"])
    )
    assert resumed["decisions"] == whole["decisions"] == 2 * STEPS
    assert resumed["git_commit"] == whole["git_commit"]  # one commit, not joined with itself


def test_resume_without_saved_parts_is_a_whole_evaluation(tmp_path, tiny_run, short_task):
    out = tmp_path / "eval.json"
    results = _evaluate(tiny_run, out, resume=True)
    assert "parts" not in results and len(results["episode_returns"]) == EPISODES


def test_parts_of_another_evaluation_are_refused_by_name(
    tmp_path, tiny_run, short_task, monkeypatch
):
    out = tmp_path / "eval.json"
    _stopped(tiny_run, out, monkeypatch)
    (part,) = partial_dir(out).glob("part-*.json")
    with pytest.raises(CTPError, match=rf"{part.name} evaluated candidates=\d+, .* has 3"):
        _evaluate(tiny_run, out, candidates=3, resume=True)
    with pytest.raises(CTPError, match=r"evaluated seed=27, this evaluation has 28"):
        _evaluate(tiny_run, out, seed=28, resume=True)
    with pytest.raises(CTPError, match=r"evaluated episodes=4, this evaluation has 6"):
        _evaluate(tiny_run, out, episodes=6, resume=True)
    with pytest.raises(CTPError, match=r"evaluated workers=1, this evaluation has 2"):
        _evaluate(tiny_run, out, workers=2, resume=True)

    weights = tiny_run / "critic.safetensors"
    original = weights.read_bytes()
    try:
        weights.write_bytes(original[:-4] + bytes(4))  # the same run folder, retrained critic
        with pytest.raises(CTPError, match=r"evaluated run="):
            _evaluate(tiny_run, out, resume=True)
    finally:
        weights.write_bytes(original)

    saved = json.loads(part.read_text())
    del saved["part"]["session"]
    part.write_text(json.dumps(saved))
    with pytest.raises(
        CTPError, match=r"not a readable evaluation part \(its part lacks 'session'"
    ):
        _evaluate(tiny_run, out, resume=True)

    part.write_text("{not json")
    with pytest.raises(CTPError, match=rf"{part.name} is not a readable evaluation part"):
        _evaluate(tiny_run, out, resume=True)


@pytest.mark.parametrize(
    ("field", "default", "other", "message"),
    [
        ("workers", 1, {"workers": 2}, r"evaluated workers=1, this evaluation has 2"),
        (
            "critic_pessimism",
            0.0,
            {"pessimism": 1.0},
            r"evaluated critic_pessimism=0.0, this evaluation has 1.0",
        ),
    ],
)
def test_parts_saved_before_the_key_named_a_setting_resume_at_its_default(
    tmp_path, tiny_run, short_task, monkeypatch, field, default, other, message
):
    whole = _evaluate(tiny_run, tmp_path / "whole.json")
    out = tmp_path / "eval.json"
    _stopped(tiny_run, out, monkeypatch)
    (part,) = partial_dir(out).glob("part-*.json")
    saved = json.loads(part.read_text())
    assert saved["key"][field] == default
    del saved["key"][field]  # as the parts of the earlier version were written
    part.write_text(json.dumps(saved))
    with pytest.raises(CTPError, match=message):
        _evaluate(tiny_run, out, resume=True, **other)
    resumed = _evaluate(tiny_run, out, resume=True)
    assert resumed["episode_scores"] == whole["episode_scores"]
    assert resumed[field] == default


def test_parts_saved_before_final_states_resume_with_none_for_their_episodes(
    tmp_path, tiny_run, short_task, monkeypatch
):
    whole = _evaluate(tiny_run, tmp_path / "whole.json")
    assert all(len(f) == 4 for f in whole["episode_final_states"])  # Maze2D (x, y, vx, vy)
    out = tmp_path / "eval.json"
    _stopped(tiny_run, out, monkeypatch)
    (part,) = partial_dir(out).glob("part-*.json")
    saved = json.loads(part.read_text())
    del saved["run"]["final_states"]  # as the parts of the earlier version were written
    part.write_text(json.dumps(saved))
    resumed = _evaluate(tiny_run, out, resume=True)
    assert resumed["episode_scores"] == whole["episode_scores"]
    assert resumed["episode_final_states"] == [None, None, *whole["episode_final_states"][2:]]


def test_a_bad_part_is_one_line_at_the_command_line(tmp_path, tiny_run, capsys):
    out = tmp_path / "eval.json"
    partial_dir(out).mkdir()
    (partial_dir(out) / "part-1-rank0.json").write_text(json.dumps({"format": 99}))
    argv = ["evaluate", str(tiny_run), "--episodes", "2", "--out", str(out), "--resume"]
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--device", "cpu", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "Traceback" not in err[0]
    assert err[0].startswith("ctp: error: ") and "part-1-rank0.json" in err[0]
    assert (partial_dir(out) / "part-1-rank0.json").is_file()


def test_wall_seconds_add_up_over_sessions_and_not_over_processes():
    parts = [
        {"session": "a", "wall_seconds": 3.0},
        {"session": "a", "wall_seconds": 5.0},
        {"session": "b", "wall_seconds": 2.0},
    ]
    assert session_wall_seconds(parts) == 7.0
    assert session_wall_seconds([]) == 0.0


def _worker(rank: int, port: int, run: str, out: str, dump: str) -> None:
    join_env(rank, WORLD, port)
    torch.set_num_threads(1)
    install_short_umaze(STEPS)
    results = _evaluate(Path(run), Path(out), resume=True)
    Path(dump, f"rank-{rank}.json").write_text(json.dumps(results))


def test_two_processes_resume_what_one_process_started(tmp_path, tiny_run, short_task, monkeypatch):
    whole = _evaluate(tiny_run, tmp_path / "whole.json")
    out, dump = tmp_path / "eval.json", tmp_path / "dump"
    dump.mkdir()
    _stopped(tiny_run, out, monkeypatch)
    mp.spawn(_worker, args=(free_port(), str(tiny_run), str(out), str(dump)), nprocs=WORLD)
    written = json.loads(out.read_text())
    assert not partial_dir(out).exists()
    for key in PER_EPISODE:
        assert written[key] == whole[key], key
    assert written["processes"] == WORLD
    assert [p["episodes"] for p in written["parts"]] == [2, 1, 1]
    assert (
        json.loads((dump / "rank-1.json").read_text())["episode_returns"]
        == (whole["episode_returns"])
    )
