from __future__ import annotations

import math

import numpy as np
import pytest

from ctp.eval.metrics import (
    latched_return,
    latency_summary_ms,
    mean,
    mean_stderr,
    median,
    p90,
    results_dict,
    stderr,
    task_score,
)
from ctp.eval.report import format_results_table
from ctp.eval.rollout import EvalRun

REQUIRED_KEYS = {
    "env",
    "sampler",
    "steps",
    "candidates",
    "episodes",
    "num_envs",
    "seed",
    "nfe_per_decision",
    "normalized_score",
    "return",
    "success_rate",
    "latency_ms",
    "decisions",
    "git_commit",
    "device",
    "date",
    "command",
    "episode_returns",
    "episode_scores",
}


def test_stderr_is_sample_std_over_sqrt_n():
    x = [1.0, 2.0, 3.0, 4.0]
    # sample variance = ((1.5^2 + 0.5^2) * 2) / 3 = 5 / 3
    assert stderr(x) == pytest.approx(math.sqrt(5 / 3) / 2)
    assert mean_stderr(x) == pytest.approx({"mean": 2.5, "stderr": math.sqrt(5 / 3) / 2})
    assert stderr([7.0]) == 0.0
    assert stderr([3.0, 3.0, 3.0]) == 0.0
    with pytest.raises(ValueError, match="empty"):
        stderr([])


def test_median_p90_and_latency_summary():
    x = np.arange(1.0, 11.0)  # 1..10
    assert mean(x) == 5.5
    assert median(x) == 5.5
    assert p90(x) == pytest.approx(9.1)  # 1 + 0.9 * 9 = rank 9.1 between 9 and 10
    assert latency_summary_ms([0.001, 0.002, 0.003]) == pytest.approx(
        {"median": 2.0, "p90": 2.8, "mean": 2.0}
    )


@pytest.mark.parametrize(
    ("mode", "R", "expected"),
    [
        ("sum", 137.0, 137.0),
        ("sum", -3.5, -3.5),
        ("kitchen", 3.0, 3.0),
        ("kitchen", 6.0, 4.0),
        ("success", 0.0, 0.0),
        ("success", 25.0, 1.0),
    ],
)
def test_task_score_modes(mode, R, expected):
    assert task_score(R, mode) == expected


def test_task_score_rejects_unknown_mode():
    with pytest.raises(ValueError, match="score mode"):
        task_score(1.0, "max")


def _run(has_success: bool = True) -> EvalRun:
    return EvalRun(
        env_id="maze2d-umaze-v1",
        score_mode="sum",
        num_envs=2,
        seed=5,
        goal_inpainting=False,
        returns=[10.0, 20.0, 30.0],
        scores=[10.0, 20.0, 30.0],
        normalized_scores=[1.0, 2.0, 6.0],
        successes=[True, False, True],
        first_rewards=[1, None, 200],
        has_success=has_success,
        lengths=[300, 300, 300],
        latencies=[0.004, 0.002, 0.003, 0.001],
        batch_sizes=[2, 2, 1, 1],
    )


def test_results_dict_has_every_key_and_the_right_numbers(fake_planner):
    planner = fake_planner(lambda o: o, candidates=7, sampler="ctm", steps=2)
    res = results_dict(_run(), planner, "maze2d-umaze-v1", 3, 5, {"note": "x", "seed": 99})
    assert set(res) >= REQUIRED_KEYS
    assert res["env"] == "maze2d-umaze-v1"
    assert (res["sampler"], res["steps"], res["candidates"], res["nfe_per_decision"]) == (
        "ctm",
        2,
        7,
        2,
    )
    assert res["episodes"] == 3 and res["num_envs"] == 2
    assert res["seed"] == 99 and res["note"] == "x"  # extra wins
    assert res["normalized_score"]["mean"] == pytest.approx(3.0)
    assert res["normalized_score"]["stderr"] == pytest.approx(math.sqrt(7.0) / math.sqrt(3.0))
    assert res["return"] == pytest.approx({"mean": 20.0, "stderr": 10.0 / math.sqrt(3.0)})
    assert res["success_rate"] == pytest.approx(2 / 3)
    assert res["latency_ms"] == pytest.approx({"median": 2.5, "p90": 3.7, "mean": 2.5})
    assert res["decisions"] == 4 and res["env_steps"] == 900
    assert res["episode_returns"] == [10.0, 20.0, 30.0]
    assert res["episode_scores"] == [1.0, 2.0, 6.0]
    assert res["episode_first_reward_steps"] == [1, None, 200]
    # DV's accounting: 300 - 1 + 1, 0 and 300 - 200 + 1 steps, D4RL-normalised (23.85 / 161.86).
    latched = [100 * (r - 23.85) / (161.86 - 23.85) for r in (300.0, 0.0, 101.0)]
    assert res["normalized_score_latched"]["mean"] == pytest.approx(np.mean(latched))
    assert results_dict(_run(False), planner, "maze2d-umaze-v1", 3, 5)["success_rate"] is None


def test_latched_return_counts_from_the_first_reward_on():
    assert latched_return(300, 1) == 300.0
    assert latched_return(300, 300) == 1.0
    assert latched_return(300, None) == 0.0


def test_results_table_is_aligned(fake_planner):
    planner = fake_planner(lambda o: o, sampler="ctm")
    a = results_dict(_run(), planner, "maze2d-umaze-v1", 3, 5)
    b = dict(a, env="maze2d-large-v1", sampler="diffusion", steps=20, nfe_per_decision=39)
    b["success_rate"] = None
    table = format_results_table([a, b])
    lines = table.splitlines()
    assert len(lines) == 4
    assert len({len(line) for line in lines}) == 1  # every column padded to one width
    assert lines[0].startswith("env") and set(lines[1]) == {"-", " "}
    assert "3.0 ± 1.5" in lines[2] and "67%" in lines[2] and "2.5 / 3.7" in lines[2]
    assert "diffusion" in lines[3] and " 39 " in lines[3] and " - " in lines[3]
    # the numeric columns end where their headers end
    assert lines[2].index("67%") + 3 == lines[0].index("success") + len("success")
