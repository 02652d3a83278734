from __future__ import annotations

import time

import numpy as np
import pytest

from ctp.errors import CTPError
from ctp.eval.latency import component_costs, measure_latency, race_latencies, round_ratios
from ctp.eval.rollout import goal_states

OBS = np.array([[1.0, 1.0, 0.0, 0.0], [3.0, 1.0, 0.1, -0.1], [3.0, 3.0, 0.0, 0.0]])


def test_measure_latency_counts_and_summarises_calls(fake_planner, pd_controller):
    planner = fake_planner(pd_controller)
    real_plan = planner.plan

    def slow_plan(obs, goals=None):
        time.sleep(0.002)
        return real_plan(obs, goals)

    planner.plan = slow_plan
    out = measure_latency(planner, OBS, warmup=2, repeats=5)
    assert planner.batch_sizes == [3] * 7  # warm-up calls happen, then the timed ones
    assert out["repeats"] == 5 and out["envs"] == 3
    assert (out["sampler"], out["steps"], out["nfe_per_decision"]) == ("fake", 1, 1)
    assert 2.0 <= out["median_ms"] <= out["p90_ms"]
    assert out["mean_ms"] >= 2.0
    with pytest.raises(CTPError, match="shape"):
        measure_latency(planner, OBS[0])
    with pytest.raises(CTPError, match="repeats"):
        measure_latency(planner, OBS, repeats=0)


def test_measure_latency_plans_with_the_goals_it_is_given(fake_planner, pd_controller):
    planner = fake_planner(pd_controller)
    seen = []
    real_plan = planner.plan

    def recording_plan(obs, goals=None):
        seen.append(goals)
        return real_plan(obs, goals)

    planner.plan = recording_plan
    goals = goal_states(np.array([[1.0, 1.0]] * 3), OBS)
    np.testing.assert_array_equal(goals, [[1.0, 1.0, 0.0, 0.0]] * 3)
    assert measure_latency(planner, OBS, goals=goals, warmup=1, repeats=2)["goals"] is True
    assert len(seen) == 3 and all(g is goals for g in seen)
    assert measure_latency(planner, OBS, warmup=1, repeats=2)["goals"] is False
    assert seen[-1] is None


def test_race_latencies_interleaves_the_planners_and_keeps_their_ratio(fake_planner, pd_controller):
    calls = []

    def slow(name: str, delay: float):
        planner = fake_planner(pd_controller, steps=int(delay * 1000))
        real_plan = planner.plan

        def plan(obs, goals=None):
            calls.append(name)
            time.sleep(delay)
            return real_plan(obs, goals)

        planner.plan = plan
        return planner

    planners = {"fast": slow("fast", 0.002), "slow": slow("slow", 0.008)}
    out = race_latencies(planners, OBS, warmup=1, repeats=4)
    assert calls == ["fast", "slow"] * 5  # one warm-up round, then 4 timed rounds, alternating
    assert list(out) == ["fast", "slow"]
    assert out["fast"]["repeats"] == 4 and out["slow"]["steps"] == 8 and out["fast"]["interleaved"]
    assert 2.0 <= out["fast"]["median_ms"] < out["slow"]["median_ms"]
    assert out["slow"]["median_ms"] >= 8.0
    assert len(out["slow"]["round_ms"]) == 4  # one time per round, paired across planners
    with pytest.raises(CTPError, match="repeats"):
        race_latencies(planners, OBS, repeats=0)
    with pytest.raises(CTPError, match="shape"):
        race_latencies(planners, OBS[0])
    alone = {"fast": measure_latency(planners["fast"], OBS, warmup=0, repeats=2)}
    with pytest.raises(CTPError, match="interleaved"):  # one planner timed alone: no rounds
        round_ratios(alone, "fast", "fast")


def test_round_ratios_pair_the_planners_round_by_round():
    race = {
        "slow": {"round_ms": [10.0, 40.0, 30.0, 20.0, 50.0]},
        "fast": {"round_ms": [1.0, 2.0, 3.0, 4.0, 5.0]},
    }
    # per-round ratios 10, 20, 10, 5, 10: quartiles 10, 10, 10; median of the times would give 10
    assert round_ratios(race, "slow", "fast") == {"q25": 10.0, "median": 10.0, "q75": 10.0}
    race["fast"]["round_ms"] = [1.0, 1.0, 2.0, 2.0, 5.0]  # ratios 10, 40, 15, 10, 10
    assert round_ratios(race, "slow", "fast") == {"q25": 10.0, "median": 10.0, "q75": 15.0}


def test_measure_latency_on_a_real_planner(tiny_planner):
    planner = tiny_planner("diffusion", steps=3, candidates=4)
    out = measure_latency(planner, OBS, warmup=1, repeats=3)
    assert (out["sampler"], out["nfe_per_decision"], out["candidates"]) == ("diffusion", 5, 4)
    assert 0 < out["median_ms"] <= out["p90_ms"]


@pytest.mark.parametrize("sampler", ["ctm", "diffusion"])
def test_component_costs(tiny_planner, sampler):
    planner = tiny_planner(sampler, candidates=8)
    out = component_costs(planner, 5, warmup=1, repeats=5)
    assert (out["envs"], out["candidates"], out["batch"], out["sampler"]) == (5, 8, 40, sampler)
    assert out["denoiser_ms"] > 0 and out["critic_invdyn_ms"] > 0
    assert out["c"] == pytest.approx(out["critic_invdyn_ms"] / out["denoiser_ms"])
    with pytest.raises(CTPError, match="E must be"):
        component_costs(planner, 0)


@pytest.mark.parametrize("sampler", ["ctm", "diffusion"])
def test_component_costs_time_the_denoiser_in_the_planner_s_worker_chunks(
    tiny_planner, sampler, monkeypatch
):
    planner = tiny_planner(sampler, candidates=8, workers=3)
    chunked, real = [], planner.in_chunks

    def spy(fn, x, cond):
        out = real(fn, x, cond)
        chunked.append((x.shape, out.shape))
        return out

    monkeypatch.setattr(planner, "in_chunks", spy)
    out = component_costs(planner, 5, warmup=1, repeats=2)
    assert out["batch"] == 40 and out["denoiser_ms"] > 0
    assert chunked == [((40, 8, 4), (40, 8, 4))] * 3  # warm-up and two timed calls
