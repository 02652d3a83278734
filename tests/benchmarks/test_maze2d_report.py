"""The Maze2D benchmark's report: built from the per-evaluation files, with its target verdicts."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from ctp.config import preset

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "maze2d.py"


@pytest.fixture
def bench(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("maze2d_bench", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(module, "RESULTS", tmp_path)
    monkeypatch.setattr(module, "OUT", tmp_path / "maze2d")
    monkeypatch.setattr(module, "CHECKPOINTS", tmp_path / "checkpoints")
    (tmp_path / "maze2d").mkdir()
    return module


def _evaluation(sampler: str, steps: int, score: float, episodes: int, wall_s: float) -> dict:
    return {
        "sampler": sampler,
        "steps": steps,
        "nfe_per_decision": steps if sampler == "ctm" else 2 * steps - 1,
        "episodes": episodes,
        "normalized_score": {"mean": score, "stderr": 2.0},
        "success_rate": 0.9,
        "latency_ms": {"median": 100.0},
        "num_envs": 16,
        "wall_seconds": wall_s,
        "git_commit": "abcdef0123",
        "date": "2026-12-12T00:00:00+00:00",
        "device": "CPU",
        "command": f"ctp evaluate run --sampler {sampler} --steps {steps}",
        "episode_scores": [score] * episodes,
    }


def _verdicts(md: str, label: str) -> list[str]:
    """The Targets section's verdicts listed under the set `label`, from every list of it."""
    lines = md.split("## Targets")[1].split("\n")
    found, under = [], False
    for line in lines:
        if line.startswith("- "):
            under = line == f"- {label}:"
        elif under and line.startswith("  - "):
            found.append(line[4:])
    return found


def _race(ctp_ms: float, d20_ms: float, c: float) -> dict:
    lat = {f"ctm-{s}": {"median_ms": ctp_ms * s} for s in (1, 2)}
    lat |= {f"diffusion-{k}": {"median_ms": ctp_ms * (2 * k - 1)} for k in (1, 2, 5, 10, 40)}
    lat["diffusion-20"] = {"median_ms": d20_ms}
    return {
        "latency_ms": lat,
        "c": c,
        "ratio_20_over_1": d20_ms / ctp_ms,
        "ratio_ceiling": (39 + c) / (1 + c),
        "device": "CPU",
        "git_commit": "abcdef0123",
        "date": "2026-12-12",
        "command": "benchmarks/maze2d.py --evals",
    }


def _put(bench, name: str, obj: dict) -> None:
    (bench.OUT / f"{name}.json").write_text(json.dumps(obj))


def test_report_reads_every_file_and_states_each_miss(bench):
    _put(bench, "maze2d-umaze-v1-ctm-1", _evaluation("ctm", 1, 100.0, 150, 900.0))
    d20 = _evaluation("diffusion", 20, 110.0, 30, 5000.0)
    d20 |= {"episode_returns": [50.0] * 30, "episode_lengths": [300] * 30}
    _put(bench, "maze2d-umaze-v1-diffusion-20", d20)
    large = _evaluation("ctm", 1, 130.0, 150, 3000.0)
    large["normalized_score_latched"] = {"mean": 140.0, "stderr": 3.0}
    # Three of the episodes: first hits at steps 11 and 291 (1-based) of 300, one never.
    large["episode_first_reward_steps"] = [11, None, 291] + [None] * 147
    large["episode_returns"] = [290.0, 0.0, 6.0] + [0.0] * 147
    large["episode_lengths"] = [300] * 150
    _put(bench, "maze2d-large-v1-ctm-1", large)
    _put(bench, "maze2d-umaze-v1-latency", _race(ctp_ms=16.0, d20_ms=320.0, c=0.0))
    run_dir = bench.CHECKPOINTS / "maze2d-umaze-v1"
    run_dir.mkdir(parents=True)
    config = json.loads(preset("tiny", "maze2d-umaze-v1").to_json())
    created = {"device": "CPU", "date": "2026-12-12T00:00:00+00:00"}
    (run_dir / "config.json").write_text(json.dumps({"config": config, "created": created}))
    sharded = _evaluation("ctm", 1, 100.0, 150, 420.0) | {"processes": 2}
    sharded["episode_scores"][:3] = [0.0, 0.0, 0.0]
    _put(bench, "maze2d-umaze-v1-ctm-1-procs2", sharded)
    _put(bench, "maze2d-large-v1-goal_arrivals-ctm-1", _evaluation("ctm", 1, 125.0, 150, 800.0))
    bench.write_report()

    md = (bench.RESULTS / "maze2d.md").read_text()
    report = json.loads((bench.RESULTS / "maze2d.json").read_text())
    assert list(report["evaluations"]) == [
        "maze2d-umaze-v1",
        "maze2d-large-v1",
        "maze2d-large-v1-goal_arrivals",
    ]
    assert [r["steps"] for r in report["evaluations"]["maze2d-umaze-v1"]] == [1, 20]
    assert (
        "| maze2d-large-v1, joined trajectory | 130.0 ± 2.0 (n=150) | not run | not run | 140.0 ± 3.0 (n=150) | 216.7"
        in md
    )
    assert "CTP-1 100.0 (n=150) vs paper Diffuser 113.9: missed by 13.9" in md
    assert "CTP-1 130.0 (n=150) vs paper Diffuser 123.0: met" in md
    # median of 11 and 291; (290 + 6) of the (290 + 10) steps from the first hits on
    assert "| 130.0 ± 2.0 | 140.0 ± 3.0 | 0.90 | 151 | 99 % | 100.0 (16 x 1) |" in md
    assert "| 100.0 ± 2.0 | - | 0.90 | - | - | 100.0 (16 x 1) |" in md  # fields not recorded
    assert "| 110.0 ± 2.0 | - | 0.90 | - | - | 100.0 (16 x 1) |" in md  # only the returns
    assert "| maze2d-large-v1, goal-arrival paths | 125.0 ± 2.0 (n=150) | not run |" in md
    assert "CTP-1 125.0 (n=150) vs paper Diffuser 123.0: met" in _verdicts(
        md, "maze2d-large-v1, goal-arrival paths"
    )
    assert "CTP-1 100.0 vs our diffusion-20 110.0 (n=30); on the same 30 episodes CTP-1" in md
    assert "episodes CTP-1 scores 100.0: missed by 10.0" in md
    assert "evaluation (fp32) 15.0 min with 1 process(es) on CPU, 16 envs" in md
    assert "(target <= 10 min: missed by 5.0 min)" in md
    assert "7.0 min with 2 process(es)" in md
    assert "(target <= 10 min: met); 147 of 150 episode scores equal the above" in md
    # ratio 20x against max(30, 0.9 * 39) = 35.1x; 16 ms against 15 ms
    race = [v for v in _verdicts(md, "maze2d-umaze-v1, joined trajectory") if "latency" in v]
    assert race[0].startswith(
        "fp32: latency ratio 20.0x (target >= 30x and >= 90 % of 39.0x: missed by 15.1x); "
        "CTP-1 16.0 ms (target <= 15 ms: missed by 1.0 ms)"
    )
    assert "CPU, commit abcdef0, 2026-12-12: `benchmarks/maze2d.py --evals`" in md
    assert "| 15.0 | abcdef0 | CPU | 2026-12-12 |" in md  # commit, machine and date of a row
    assert (
        "- maze2d-umaze-v1, joined trajectory, diffusion 20, fp32, seeds 0-29: `ctp evaluate run --sampler diffusion --steps 20`"
        in md
    )
    assert (bench.RESULTS / "maze2d-score.png").stat().st_size > 0
    assert (
        "| maze2d-umaze-v1, joined trajectory | `tiny` preset | 32 / 1 | 32 / 15 | 12 x 8 @ 0.001 |"
        in md
    )
    assert (
        "| maze2d-umaze-v1, joined trajectory | paper | 256 / 2 | 32 / 15 | 1,000,000 x 128 @ 0.0002 |"
        in md
    )
    assert (
        "| maze2d-large-v1, joined trajectory | paper |" not in md
    )  # no checkpoint folder, no training rows
    assert (bench.RESULTS / "maze2d-latency.png").stat().st_size > 0


def test_a_met_latency_target_says_so_and_every_switch_s_race_gets_its_own_verdicts(bench):
    race = _race(ctp_ms=20.0, d20_ms=500.0, c=0.1)
    keys = ("latency_ms", "c", "ratio_20_over_1", "ratio_ceiling")
    race["bf16"] = {k: v for k, v in _race(ctp_ms=10.0, d20_ms=380.0, c=0.1).items() if k in keys}
    race["compiled"] = {
        k: v for k, v in _race(ctp_ms=14.0, d20_ms=420.0, c=0.2).items() if k in keys
    }
    race["two_threads"] = {
        k: v for k, v in _race(ctp_ms=8.0, d20_ms=248.0, c=0.05).items() if k in keys
    } | {"threads": 2, "ratio_rounds": {"q25": 29.0, "median": 31.0, "q75": 33.5}}
    race["compiled_two_threads"] = {
        k: v for k, v in _race(ctp_ms=16.0, d20_ms=560.0, c=0.05).items() if k in keys
    } | {"threads": 2}
    race["two_workers"] = {
        k: v for k, v in _race(ctp_ms=11.0, d20_ms=400.0, c=0.05).items() if k in keys
    } | {"threads": 1, "workers": 2}
    _put(bench, "maze2d-medium-v1-latency", race)
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    label = "maze2d-medium-v1, joined trajectory"
    verdicts = _verdicts(md, label)
    assert (
        "fp32: latency ratio 25.0x (target >= 30x and >= 90 % of 35.5x: missed by 7.0x); "
        "CTP-1 20.0 ms (target <= 15 ms: missed by 5.0 ms); CPU, commit abcdef0" in verdicts
    )
    assert f"{label}, fp32: CTP-1 20.0 ms, diffusion-20 500.0 ms" in md
    assert (
        "bf16 autocast: latency ratio 38.0x (target >= 30x and >= 90 % of 35.5x: met); "
        "CTP-1 10.0 ms (target <= 15 ms: met); CPU, commit abcdef0" in verdicts
    )
    assert f"{label}, bf16 autocast: CTP-1 10.0 ms, diffusion-20 380.0 ms, ratio 38.0x" in md
    assert (
        "fp32, torch.compile: latency ratio 30.0x (target >= 30x and >= 90 % of 32.7x: "
        "met); CTP-1 14.0 ms (target <= 15 ms: met); CPU, commit abcdef0" in verdicts
    )
    assert (
        "fp32, 2 threads: latency ratio 31.0x, rounds' quartiles 29.0-33.5x (target "
        ">= 30x and >= 90 % of 37.2x: missed by 2.5x); CTP-1 8.0 ms (target <= 15 ms: met); "
        "CPU, commit abcdef0" in verdicts
    )
    assert f"{label}, fp32, 2 threads: CTP-1 8.0 ms, diffusion-20 248.0 ms, ratio 31.0x, " in md
    assert (
        "fp32, torch.compile, 2 threads: latency ratio 35.0x (target >= 30x and >= 90 % "
        "of 37.2x: met); CTP-1 16.0 ms (target <= 15 ms: missed by 1.0 ms); CPU, commit abcdef0"
        in verdicts
    )
    assert (
        "fp32, 2 workers x 1 thread: latency ratio 36.4x (target >= 30x and >= 90 % "
        "of 37.2x: met); CTP-1 11.0 ms (target <= 15 ms: met); CPU, commit abcdef0" in verdicts
    )
    assert bench._verdict(False, 0.03, "x") == "missed by 0.03x"  # not "0.0x"
    assert bench._verdict(False, 0.06, "x") == "missed by 0.1x"


def test_runs_with_a_longer_teacher_get_their_own_rows(bench):
    base = "maze2d-medium-v1-goal_inpainting"
    _put(bench, f"{base}-ctm-1", _evaluation("ctm", 1, 20.0, 150, 900.0))
    _put(bench, f"{base}-teacher30000-ctm-1", _evaluation("ctm", 1, 60.0, 150, 900.0))
    _put(bench, f"{base}-teacher5000-ctm-1", _evaluation("ctm", 1, 10.0, 150, 900.0))
    _put(bench, f"{base}-teacher30000-id20000-ctm-1", _evaluation("ctm", 1, 70.0, 150, 900.0))
    relative = f"{base}-teacher30000-id20000-rel2"
    _put(bench, f"{relative}-ctm-1", _evaluation("ctm", 1, 80.0, 150, 900.0))
    _put(bench, f"{relative}-idnoise0.05-ctm-1", _evaluation("ctm", 1, 85.0, 30, 900.0))
    _put(bench, "maze2d-medium-v1-ctm-1", _evaluation("ctm", 1, 15.0, 150, 900.0))
    bench.write_report()
    report = json.loads((bench.RESULTS / "maze2d.json").read_text())
    assert list(report["evaluations"]) == [
        base,
        f"{base}-teacher5000",
        f"{base}-teacher30000",
        f"{base}-teacher30000-id20000",
        f"{base}-teacher30000-id20000-rel2",
        f"{base}-teacher30000-id20000-rel2-idnoise0.05",
        "maze2d-medium-v1",
    ]
    md = (bench.RESULTS / "maze2d.md").read_text()
    label = "maze2d-medium-v1, per-target episodes, goal inpainted at H-1, teacher 30,000 steps"
    assert f"| {label} | 60.0 ± 2.0 (n=150) |" in md
    assert "CTP-1 60.0 (n=150) vs paper Diffuser 121.5: missed by 61.5" in _verdicts(md, label)
    assert bench._label(f"{base}-teacher5000").endswith("H-1, teacher 5,000 steps")
    assert f"{label}, inverse dynamics 20,000 steps | 70.0 ± 2.0 (n=150) |" in md
    rel = f"{label}, inverse dynamics 20,000 steps on its first 2 dims (x, y) relative to s_k"
    assert f"| {rel} | 80.0 ± 2.0 (n=150) |" in md
    noisy = f"{rel}, trained with noise 0.05 on s_(k+M) | 85.0 ± 2.0 (n=30) |"
    assert noisy in md


def test_the_headline_rows_are_the_sets_trained_as_the_preset_trains_today(bench):
    def commit_set(name: str, config: dict) -> None:
        run_dir = bench.CHECKPOINTS / name
        run_dir.mkdir(parents=True)
        created = {"device": "CPU", "date": "2026-12-16T00:00:00+00:00"}
        (run_dir / "config.json").write_text(json.dumps({"config": config, "created": created}))

    today = json.loads(bench.run_config("cpu", "maze2d-umaze-v1", "goal_inpainting").to_json())
    older = json.loads(json.dumps(today))
    older["train"]["inverse_dynamics"]["steps"] = 5_000
    chosen = "maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02"
    commit_set("maze2d-umaze-v1-goal_inpainting", older)
    commit_set(chosen, today | {"train": today["train"] | {"device": "cuda"}})  # trained elsewhere
    commit_set("maze2d-umaze-v1", today)  # the same config under another paths' name: not it
    _put(bench, "maze2d-umaze-v1-goal_inpainting-ctm-1", _evaluation("ctm", 1, 99.0, 150, 900.0))
    _put(bench, f"{chosen}-ctm-1", _evaluation("ctm", 1, 140.0, 150, 900.0))
    _put(bench, f"{chosen}-ctm-2", _evaluation("ctm", 2, 145.0, 150, 900.0))
    fresh = _evaluation("ctm", 1, 110.0, 150, 900.0) | {"seed": 1000}
    fresh["command"] = "ctp evaluate run --sampler ctm --steps 1 --seed 1000"
    _put(bench, f"{chosen}-ctm-1-seed1000", fresh)
    _put(bench, f"{chosen}-ctm-1-seed200", _evaluation("ctm", 1, 150.0, 30, 900.0) | {"seed": 200})
    bf16 = _evaluation("ctm", 1, 140.0, 150, 600.0) | {"precision": "bf16"}
    _put(bench, f"{chosen}-ctm-1-bf16", bf16)  # a rerun, not an other-seeds cell
    for z, score in ((12, 30.0), (3, 60.0)):  # the inverse dynamics retrained on other seeds
        _put(bench, f"{chosen}-idseed{z}-ctm-1", _evaluation("ctm", 1, score, 150, 900.0))
    _put(bench, f"{chosen}-idseed4-ctm-2", _evaluation("ctm", 2, 1.0, 150, 900.0))  # not CTP-1
    for n, score in ((20_000, 155.0), (5_000, 147.0)):  # the student distilled for longer
        _put(bench, f"{chosen}-student{n}-ctm-1", _evaluation("ctm", 1, score, 150, 900.0))
    one = _evaluation("ctm", 1, 152.0, 150, 300.0) | {"candidates": 1}
    _put(bench, f"{chosen}-ctm-1-n1", one)  # one candidate: no critic choice
    _put(bench, f"{chosen}-ctm-1-n5", _evaluation("ctm", 1, 160.0, 150, 300.0) | {"candidates": 5})
    _put(bench, f"{chosen}-ctm-2-n1", _evaluation("ctm", 2, 1.0, 150, 300.0) | {"candidates": 1})
    d20 = _evaluation("diffusion", 20, 133.0, 30, 900.0) | {"candidates": 1}
    _put(bench, f"{chosen}-diffusion-20-n1", d20)  # the headline's one-candidate baseline

    assert bench.preset_sets() == {"maze2d-umaze-v1": chosen}
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    assert "CTP-1 with 5 candidates on seeds 0-149 160.0 (n=150) vs paper Diffuser 113.9: met" in md
    assert (
        f"| maze2d-umaze-v1 | `{chosen}` | 140.0 ± 2.0 (n=150) | 150.0 ± 2.0 (n=30, seeds 200-229); "
        "110.0 ± 2.0 (n=150, seeds 1000-1149) | 60.0 ± 2.0 (n=150, seed 3); 30.0 ± 2.0 (n=150, "
        "seed 12) | 147.0 ± 2.0 (n=150, 5,000 student steps); 155.0 ± 2.0 (n=150, 20,000 "
        "student steps) | not run | 152.0 ± 2.0 (N = 1, n=150, seeds 0-149); 160.0 ± 2.0 (N = 5, "
        "n=150, seeds 0-149) | 145.0 ± 2.0 (n=150) | not run | "
        "133.0 ± 2.0 (n=30) | 154.1" in md
    )
    assert (
        "| maze2d-medium-v1 | no committed set trains as the preset does today "
        "| - | - | - | - | - | - | - | - |" in md
    )
    assert bench._label(f"{chosen}-student5000").endswith("on s_(k+M), student 5,000 steps")
    assert bench._label(f"{chosen}-absorbing").endswith(
        "on s_(k+M), critic on returns with an absorbing end"
    )
    assert bench._budgets(f"{chosen}-absorbing")[8] == 1 and bench._budgets(chosen)[8] == 0
    refit = f"{chosen}-student1000-adaptivedsm-critic20000-expectile0.9"
    assert bench._label(refit).endswith(
        "student 1,000 steps (adaptive lambda_DSM), critic 20,000 steps, critic expectile 0.9"
    )
    assert bench._budgets(refit)[6:] == (1000, "-adaptivedsm", 0, 20000, 0.9, 0, 0.0)
    ensemble = f"{refit}-critics5-pessimism0.5"
    assert bench._label(ensemble).endswith(
        "critic expectile 0.9, 5 critics, plans scored by mean - 0.5 x std"
    )
    assert bench._budgets(ensemble)[-2:] == (5, 0.5)
    assert bench.critic_source(ensemble) == refit
    assert bench._budgets(f"{chosen}-expectile0.7")[9:11] == (0, 0.7)
    report = json.loads((bench.RESULTS / "maze2d.json").read_text())
    student_sets = [n for n in report["evaluations"] if "-student" in n]
    assert student_sets == [f"{chosen}-student5000", f"{chosen}-student20000"]
    headline, every = md.split("## Targets")[1].split("Every set:")
    assert "CTP-1 140.0 (n=150) vs paper Diffuser 113.9: met" in headline
    assert (
        "CTP-1 on seeds 1000-1149 110.0 (n=150) vs paper Diffuser 113.9: missed by 3.9" in headline
    )
    assert "CTP-1 99.0" not in headline and "CTP-1 99.0 (n=150)" in every
    # the 10-minute target times the benchmark's own U-Maze set: the headline one now
    (label,) = [
        line[2:-1]
        for line in headline.split("\n")
        if line.startswith("- maze2d-umaze-v1") and line.endswith("noise 0.02 on s_(k+M):")
    ]
    assert "teacher 10,000 steps, inverse dynamics 20,000 steps, trained with noise" in label
    verdicts = _verdicts(md, label)
    assert (
        "150-episode CTP-1 evaluation (fp32) 15.0 min with 1 process(es) on CPU, 16 envs at a "
        "time per process (target <= 10 min: missed by 5.0 min)" in verdicts
    )
    # the bf16 re-run of the same episodes is timed too, and compared episode by episode
    assert (
        "150-episode CTP-1 evaluation (bf16) 10.0 min with 1 process(es) on CPU, 16 envs at a "
        "time per process (target <= 10 min: met); 150 of 150 episode scores equal the above"
        in verdicts
    )
    # every evaluation carries its seeds; the re-run sits beside the set's other rows
    assert "| ctm | 1 | 1 | fp32 | 150 | 1000-1149 | 110.0 ± 2.0 |" in md
    assert "| ctm | 2 | 2 | fp32 | 150 | 0-149 | 145.0 ± 2.0 |" in md
    assert "| ctm | 1 | 1 | bf16 | 150 | 0-149 | 140.0 ± 2.0 |" in md
    assert (
        "ctm 1, fp32, seeds 1000-1149: `ctp evaluate run --sampler ctm --steps 1 --seed 1000`" in md
    )
    report = json.loads((bench.RESULTS / "maze2d.json").read_text())
    assert [(r.get("precision"), r.get("seed")) for r in report["reruns"][chosen]] == [
        (None, 200),
        (None, 1000),
        ("bf16", None),
    ]
    assert [r["steps"] for r in report["evaluations"][chosen]] == [1, 2]  # re-runs kept apart


def _ctp_1(score: float) -> list[dict]:
    """One set's results: CTP 1 step alone, 150 episodes."""
    return [_evaluation("ctm", 1, score, 150, 900.0)]


def test_a_retrained_students_headline_counts_its_siblings_distilled_longer_alone(bench):
    head = "maze2d-large-v1-goal_inpainting-teacher10000-id20000-idnoise0.05"
    name = f"{head}-student1000-adaptivedsm-absorbing-critic50000"

    results = {
        name: _ctp_1(138.0),
        f"{head}-student2000-adaptivedsm-absorbing-critic50000": _ctp_1(35.0),  # longer: counted
        f"{head}-student500-adaptivedsm-absorbing-critic50000": _ctp_1(120.0),  # shorter
        f"{head}-student5000-dsm0.01-absorbing-critic50000": _ctp_1(10.0),  # another DSM weight
        f"{head}-student2000-adaptivedsm": _ctp_1(99.0),  # another critic
        f"{name}-student3000": _ctp_1(50.0),  # retrained on top of the headline set itself
    }
    cell = bench._retrained(results, name, "student", "{:,} student steps")
    assert (
        cell == "35.0 ± 2.0 (n=150, 2,000 student steps); 50.0 ± 2.0 (n=150, 3,000 student steps)"
    )
    assert bench._retrained(results, head, "student", "{:,} student steps") == "not run"


def test_the_headline_counts_its_sets_with_a_longer_teacher_and_a_student_as_long_or_longer(bench):
    tail = "-id20000-idnoise0.05-student1000-adaptivedsm-absorbing-critic50000"
    name = f"maze2d-large-v1-goal_inpainting-teacher10000{tail}"

    large, medium = "maze2d-large-v1-goal_inpainting", "maze2d-medium-v1-goal_inpainting"
    scores = [(name, 138.0), (f"{large}-teacher30000{tail}", 150.0)]  # longer: counted
    scores += [(f"{large}-teacher5000{tail}", 90.0)]  # shorter
    scores += [(f"{large}-teacher30000{tail[:-15]}", 99.0), (f"{medium}-teacher30000{tail}", 160.0)]
    longer_student = tail.replace("-student1000-", "-student5000-")  # counted, and named
    shorter_student = tail.replace("-student1000-", "-student500-")  # not counted
    scores += [(f"{large}-teacher60000{longer_student}", 170.0)]
    scores += [(f"{large}-teacher60000{shorter_student}", 80.0)]
    results = {n: _ctp_1(score) for n, score in scores}  # 4th, 5th: another critic, maze
    cell = bench._retrained(results, name, "teacher", "{:,} teacher steps")
    assert cell == (
        "150.0 ± 2.0 (n=150, 30,000 teacher steps); "
        "170.0 ± 2.0 (n=150, 60,000 teacher steps, student 5,000 steps)"
    )
    assert bench._retrained(results, "maze2d-large-v1-goal_inpainting", "teacher", "") == (
        "not run"
    )


def test_the_script_evaluates_the_set_trained_as_it_trains_and_names_reseeded_runs(
    bench, tmp_path, monkeypatch
):
    import argparse

    import ctp.eval.workflow
    import ctp.training.train

    config = json.loads(bench.run_config("cpu", "maze2d-large-v1", "goal_inpainting").to_json())
    chosen = "maze2d-large-v1-goal_inpainting-teacher10000-id20000-idnoise0.05"
    for name, noise in ((chosen, 0.05), (f"{chosen[:-4]}0.03", 0.03)):
        run_dir = bench.CHECKPOINTS / name
        run_dir.mkdir(parents=True)
        cfg = json.loads(json.dumps(config))
        cfg["train"]["inverse_dynamics_noise"] = noise
        (run_dir / "config.json").write_text(json.dumps({"config": cfg, "created": {}}))
    trained, evaluated = [], []

    def fake_evaluate(run_dir, **kwargs):
        evaluated.append((Path(run_dir).name, kwargs["seed"], Path(kwargs["out"]).name))
        assert kwargs["resume"] is True  # a stopped evaluation goes on from its saved episodes
        result = _evaluation("ctm", 1, 120.0, 150, 900.0) | {"seed": kwargs["seed"]}
        Path(kwargs["out"]).write_text(json.dumps(result))
        return result, kwargs["out"], None

    monkeypatch.setattr(
        ctp.training.train,
        "train",
        lambda cfg, data, run_dir, **_: trained.append(Path(run_dir).name),
    )
    monkeypatch.setattr(ctp.eval.workflow, "evaluate_run", fake_evaluate)
    (tmp_path / "maze2d-large-v1.hdf5").write_bytes(b"")  # present: not regenerated
    args = argparse.Namespace(
        preset="cpu",
        paths="goal_inpainting",
        data_dir=tmp_path,
        latency=False,
        rerun_latency=False,
        latency_tag="",
        evals=["ctm-1"],
        episodes=150,
        expensive_episodes=30,
        expensive_from=10,
        envs=5,
        device="cpu",
        seed=1000,
    )
    bench.run_maze("maze2d-large-v1", args)
    assert trained == [chosen]
    assert evaluated == [(chosen, 1000, f"{chosen}-ctm-1-seed1000.json")]
    bench.run_maze("maze2d-large-v1", args)  # the file is there: not evaluated again
    assert len(evaluated) == 1
    md = (bench.RESULTS / "maze2d.md").read_text()
    assert "| 120.0 ± 2.0 (n=150, seeds 1000-1149) |" in md  # the headline's other-seeds cell


def test_fewer_candidates_get_their_own_table_paired_with_fifty(bench):
    base = "maze2d-large-v1-goal_inpainting"
    assert "## Fewer candidates" not in _report_without_candidates(bench, base)
    one = _evaluation("ctm", 1, 130.0, 150, 900.0) | {"candidates": 1}
    one["episode_scores"] = [100.0 + i % 2 * 60.0 for i in range(150)]  # mean 130, vs 110 each
    _put(bench, f"{base}-ctm-1-n1", one)
    other = _evaluation("ctm", 1, 90.0, 30, 900.0) | {"candidates": 10, "seed": 1000}
    _put(bench, f"{base}-ctm-1-n10", other)
    _put(bench, f"{base}-ctm-7-n1", _evaluation("ctm", 7, 1.0, 30, 900.0))  # not in PLAN
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    table = md.split("## Fewer candidates")[1].split("## Training")[0]
    label = "maze2d-large-v1, per-target episodes, goal inpainted at H-1"
    fresh = _evaluation("ctm", 1, 120.0, 30, 900.0) | {"candidates": 1, "seed": 1000}
    _put(bench, f"{base}-ctm-1-n1-seed1000", fresh)
    rerun = _evaluation("ctm", 1, 100.0, 30, 900.0) | {"seed": 1000}
    _put(bench, f"{base}-ctm-1-seed1000", rerun)
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    table = md.split("## Fewer candidates")[1].split("## Training")[0]
    assert f"| {label} | ctm 1 | 1 | 0-149 | 130.0 ± 2.0 (n=150) | +20.0 ± 2.5 | 0.90 |" in table
    assert f"| {label} | ctm 1 | 1 | 1000-1029 | 120.0 ± 2.0 (n=30) | +20.0 ± 0.0 |" in table
    assert f"| {label} | ctm 1 | 10 | 1000-1029 | 90.0 ± 2.0 (n=30) | -10.0 ± 0.0 |" in table
    rows = [line for line in table.splitlines() if line.startswith(f"| {label}")]
    assert [row.split(" | ")[2:4] for row in rows] == [
        ["1", "0-149"],
        ["1", "1000-1029"],
        ["10", "1000-1029"],
    ]
    assert "ctm 7" not in table
    verdicts = _verdicts(md, label)
    assert (
        "CTP-1 with one candidate on seeds 0-149 130.0 (n=150) vs paper Diffuser 123.0: met"
        in verdicts
    )
    assert (
        "CTP-1 with one candidate on seeds 1000-1029 120.0 (n=30) vs paper Diffuser 123.0: "
        "missed by 3.0" in verdicts
    )
    assert f"| {label} | ctm, N = 1 | 1 | 1 |" in md  # every evaluation, with its candidates
    report = json.loads((bench.RESULTS / "maze2d.json").read_text())
    assert [r["candidates"] for r in report["candidates"][base]] == [1, 1, 10]


def _report_without_candidates(bench, base: str) -> str:
    _put(bench, f"{base}-ctm-1", _evaluation("ctm", 1, 110.0, 150, 900.0))
    bench.write_report()
    return (bench.RESULTS / "maze2d.md").read_text()


def test_one_candidate_sweeps_get_their_table_headline_cell_and_paired_verdict(bench):
    base = "maze2d-large-v1-goal_inpainting"
    label = "maze2d-large-v1, per-target episodes, goal inpainted at H-1"
    assert "## One candidate per decision" not in _report_without_candidates(bench, base)
    ctp = _evaluation("ctm", 1, 130.0, 150, 300.0) | {"candidates": 1}
    ctp["episode_scores"] = [100.0 + i % 2 * 60.0 for i in range(150)]  # mean 130
    _put(bench, f"{base}-ctm-1-n1", ctp)
    # CTP alone is no sweep: the table needs both samplers
    bench.write_report()
    assert "## One candidate per decision" not in (bench.RESULTS / "maze2d.md").read_text()
    d20 = _evaluation("diffusion", 20, 125.0, 30, 3000.0) | {"candidates": 1}
    d20["episode_scores"] = [140.0] * 30  # the first 30 CTP episodes average 130: 10 below
    _put(bench, f"{base}-diffusion-20-n1", d20)
    d5 = _evaluation("diffusion", 5, 90.0, 150, 900.0) | {"candidates": 1}
    _put(bench, f"{base}-diffusion-5-n1", d5)
    other_seeds = _evaluation("diffusion", 1, 1.0, 150, 900.0) | {"candidates": 1, "seed": 1000}
    _put(bench, f"{base}-diffusion-1-n1-seed1000", other_seeds)  # not the sweep's episodes
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    table = md.split("## One candidate per decision, every sampler")[1].split("## Training")[0]
    assert (
        "| maze | CTP 1 step | CTP 2 steps | diffusion K=1 | diffusion K=2 | diffusion K=5 | "
        "diffusion K=10 | diffusion K=20 | diffusion K=40 | CTP 1 step minus diffusion K=20, "
        "paired |" in table
    )
    assert (
        f"| {label} | 130.0 ± 2.0 (n=150) | not run | not run | not run | 90.0 ± 2.0 (n=150) | "
        "not run | 125.0 ± 2.0 (n=30) | not run | -10.0 ± 5.6 (first 30) |" in table
    )
    assert (
        "with one candidate each, on the same 30 episodes, CTP-1 130.0 vs our "
        "diffusion-20 140.0: missed by 10.0" in _verdicts(md, label)
    )
    # the fewer-candidates table pairs diffusion K = 20 with its 50-candidate run, first 30
    _put(bench, f"{base}-diffusion-20", _evaluation("diffusion", 20, 120.0, 10, 3000.0))
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    fewer = md.split("## Fewer candidates")[1].split("## One candidate")[0]
    assert (
        f"| {label} | diffusion 20 | 1 | 0-29 | 125.0 ± 2.0 (n=30) | +20.0 ± 0.0 (first 10) |"
        in (fewer)
    )


def _checkpoint_sets(bench, names, own: str) -> None:
    """Checkpoint folders whose stage and normaliser files hold the same bytes, but for `own`,
    which holds each set's name."""
    for name in names:
        run_dir = bench.CHECKPOINTS / name
        run_dir.mkdir(parents=True)
        for file in [*bench.SHARED_STAGES, "student.safetensors"]:
            (run_dir / file).write_bytes(name.encode() if file == own else b"the same bytes")
        stats = {"states": {"low": [0.0], "high": [1.0]}, "return_min": 0.0, "return_max": 1.0}
        if own == "normalizers.json":
            stats["states"] = {"low": [len(name)], "high": [1.0]}
        (run_dir / "normalizers.json").write_text(json.dumps(stats))


def test_an_absorbing_critics_set_borrows_its_sources_one_candidate_runs_of_both_samplers(bench):
    source = (
        "maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02-student1000-adaptivedsm"
    )
    refit = f"{source}-absorbing-critic50000"
    _checkpoint_sets(bench, (source, refit), own="critic.safetensors")
    stats = json.loads((bench.CHECKPOINTS / refit / "normalizers.json").read_text())
    returns = stats | {"return_max": 100.0}  # the absorbing end's returns: a wider range
    (bench.CHECKPOINTS / refit / "normalizers.json").write_text(json.dumps(returns))
    one = {"candidates": 1}
    _put(bench, f"{source}-ctm-1", _evaluation("ctm", 1, 50.0, 150, 900.0))
    _put(bench, f"{source}-ctm-1-n1", _evaluation("ctm", 1, 130.0, 150, 300.0) | one)
    _put(bench, f"{source}-ctm-2-n1", _evaluation("ctm", 2, 131.0, 150, 300.0) | one)
    _put(bench, f"{source}-ctm-1-n10", _evaluation("ctm", 1, 90.0, 150, 300.0) | {"candidates": 10})
    _put(bench, f"{refit}-ctm-1", _evaluation("ctm", 1, 140.0, 150, 900.0))
    assert (
        bench.one_candidate_source(refit) == source and bench.one_candidate_source(source) is None
    )
    # CTP runs come only from the set whose student this is, never from a diffusion source.
    assert bench.teacher_source(refit, one_candidate=True) is None  # none here
    runs = bench._candidate_runs(refit)
    assert [(r["steps"], r["candidates"], r["borrowed_from"]) for r in runs] == [
        (1, 1, source),
        (2, 1, source),
    ]  # not the 10-candidate run: that one asked the source's critic
    assert [r["normalized_score"]["mean"] for r in bench.collect()[0][refit]] == [140.0]
    stats["states"] = {"low": [0.5], "high": [1.0]}  # other state statistics: not the same plans
    (bench.CHECKPOINTS / refit / "normalizers.json").write_text(json.dumps(stats))
    assert bench.one_candidate_source(refit) is None and bench._candidate_runs(refit) == []
    (bench.CHECKPOINTS / refit / "normalizers.json").write_text(json.dumps(returns))
    (bench.CHECKPOINTS / refit / "student.safetensors").write_bytes(b"another student")
    assert bench.one_candidate_source(refit) is None and bench._candidate_runs(refit) == []


def test_a_retrained_students_set_borrows_diffusion_runs_only_with_byte_identical_stages(bench):
    source = "maze2d-medium-v1-goal_inpainting-teacher10000-id20000-idnoise0.02"
    variant = f"{source}-student1000-dsm0.1-adaptivedsm"
    _checkpoint_sets(bench, (source, variant), own="student.safetensors")
    assert bench.teacher_source(variant) == source and bench.teacher_source(source) is None
    assert bench._label(variant).endswith(
        "student 1,000 steps (lambda_DSM 0.1, adaptive lambda_DSM)"
    )
    _put(bench, f"{source}-ctm-1", _evaluation("ctm", 1, 100.0, 150, 900.0))
    _put(bench, f"{source}-diffusion-20", _evaluation("diffusion", 20, 120.0, 30, 900.0))
    _put(bench, f"{variant}-ctm-1", _evaluation("ctm", 1, 125.0, 150, 900.0))
    one = {"candidates": 1}
    _put(bench, f"{source}-ctm-1-n1", _evaluation("ctm", 1, 101.0, 150, 300.0) | one)
    _put(bench, f"{source}-diffusion-20-n1", _evaluation("diffusion", 20, 130.0, 150, 900.0) | one)
    _put(bench, f"{variant}-ctm-1-n1", _evaluation("ctm", 1, 135.0, 150, 300.0) | one)
    evaluations, _ = bench.collect()
    borrowed = [r for r in evaluations[variant] if r["sampler"] == "diffusion"]
    assert [r["borrowed_from"] for r in borrowed] == [source]
    runs = bench._candidate_runs(variant)
    assert [(r["sampler"], r["normalized_score"]["mean"]) for r in runs] == [
        ("ctm", 135.0),
        ("diffusion", 130.0),
    ]
    assert "borrowed_from" not in runs[0] and runs[1]["borrowed_from"] == source
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    assert "| diffusion (its teacher source's run) | 20 |" in md
    assert "CTP-1 125.0 vs our diffusion-20 120.0 (n=30)" in md
    # A critic that differs by one byte: only the one-candidate run, which never consults
    # the critic, is still borrowed; a teacher that differs: nothing is.
    (bench.CHECKPOINTS / variant / "critic.safetensors").write_bytes(b"the same bytez")
    assert bench.teacher_source(variant) is None
    assert bench.teacher_source(variant, one_candidate=True) == source
    assert [r["sampler"] for r in bench._candidate_runs(variant)] == ["ctm", "diffusion"]
    assert [r["sampler"] for r in bench.collect()[0][variant]] == ["ctm"]
    (bench.CHECKPOINTS / variant / "teacher.safetensors").write_bytes(b"the same bytez")
    assert bench.teacher_source(variant, one_candidate=True) is None
    assert [r["sampler"] for r in bench._candidate_runs(variant)] == ["ctm"]


def test_another_student_with_the_critic_of_its_sibling_borrows_the_siblings_runs(bench):
    source = "maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02"
    headline = f"{source}-student1000-adaptivedsm-absorbing-critic50000"
    longer = f"{source}-student5000-adaptivedsm-absorbing-critic50000"
    weak = f"{source}-student1000-dsm0.01-absorbing-critic50000"
    other = f"{source}-student5000-adaptivedsm-critic50000"  # another critic: not a sibling
    _checkpoint_sets(bench, (source, headline, longer, weak, other), own="student.safetensors")
    (bench.CHECKPOINTS / source / "critic.safetensors").write_bytes(b"the 5 000-step critic")
    assert bench._student_siblings(longer) == [headline, weak]
    assert bench.teacher_source(weak) == headline  # the first sibling with the same files
    assert bench._student_siblings(source) == []
    _put(bench, f"{headline}-diffusion-20", _evaluation("diffusion", 20, 120.0, 30, 900.0))
    _put(bench, f"{longer}-ctm-1", _evaluation("ctm", 1, 125.0, 150, 900.0))
    assert bench.teacher_source(longer) == headline
    borrowed = [r for r in bench.collect()[0][longer] if r["sampler"] == "diffusion"]
    assert [(r["normalized_score"]["mean"], r["borrowed_from"]) for r in borrowed] == [
        (120.0, headline)
    ]
    (bench.CHECKPOINTS / longer / "critic.safetensors").write_bytes(b"a critic fitted again")
    assert bench.teacher_source(longer) is None
    assert bench.teacher_source(longer, one_candidate=True) == source


def test_a_refitted_critics_set_borrows_its_sources_one_candidate_diffusion_runs(bench):
    source = "maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02"
    refit = f"{source}-critic50000"
    _checkpoint_sets(bench, (source, refit), own="critic.safetensors")
    one, ten = {"candidates": 1}, {"candidates": 10}
    _put(bench, f"{source}-diffusion-20-n1", _evaluation("diffusion", 20, 130.0, 150, 900.0) | one)
    _put(bench, f"{source}-diffusion-20-n10", _evaluation("diffusion", 20, 90.0, 150, 900.0) | ten)
    _put(bench, f"{source}-diffusion-20", _evaluation("diffusion", 20, 120.0, 30, 900.0))
    _put(bench, f"{refit}-ctm-1", _evaluation("ctm", 1, 125.0, 150, 900.0))
    assert bench.teacher_source(refit) is None
    assert bench.teacher_source(refit, one_candidate=True) == source
    runs = bench._candidate_runs(refit)
    assert [(r["normalized_score"]["mean"], r["borrowed_from"]) for r in runs] == [(130.0, source)]
    assert [r["sampler"] for r in bench.collect()[0][refit]] == ["ctm"]
    bench.write_report()
    table = (bench.RESULTS / "maze2d.md").read_text().split("## Refitted critics")[1]
    table = table.split("\n## ")[0]
    assert "| ctm 1 | 50 |" in table and "| diffusion" not in table  # its own runs only


def test_a_refitted_critics_set_is_paired_with_its_source_on_the_same_evaluation(bench):
    source = (
        "maze2d-large-v1-goal_inpainting-teacher10000-id20000-idnoise0.05-student1000-adaptivedsm"
    )
    refit = f"{source}-critic50000-expectile0.9"
    assert bench.critic_source(refit) == source and bench.critic_source(source) is None
    assert bench.critic_source(f"{source}-absorbing") == source
    theirs = _evaluation("ctm", 1, 50.0, 150, 900.0) | {"episode_scores": [60.0, 40.0] * 75}
    _put(bench, f"{source}-ctm-1", theirs)
    _put(bench, f"{refit}-ctm-1", _evaluation("ctm", 1, 120.0, 150, 900.0))
    one = {"candidates": 1, "episode_scores": [130.0] * 150}
    _put(bench, f"{refit}-ctm-1-n1", _evaluation("ctm", 1, 130.0, 150, 300.0) | one)
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    table = md.split("## Refitted critics")[1].split("\n## ")[0]
    label = bench._label(refit)
    assert label.endswith("(adaptive lambda_DSM), critic 50,000 steps, critic expectile 0.9")
    # 120 minus 60, 40, 60, ...: +60 and +80 alternately.
    stderr = np.std([60.0, 80.0] * 75, ddof=1) / np.sqrt(150)
    assert (
        f"| {label} | ctm 1 | 50 | 0-149 | 120.0 ± 2.0 (n=150) | 50.0 ± 2.0 (n=150) | "
        f"+70.0 ± {stderr:.1f} |" in table
    )
    assert f"| {label} | ctm 1 | 1 | 0-149 | 130.0 ± 2.0 (n=150) | not run | not run |" in table


def test_an_evaluation_stopped_part_way_is_listed_as_unfinished_and_counted_nowhere(bench):
    from ctp.eval.resume import Progress
    from ctp.eval.rollout import EvalRun

    name = "maze2d-umaze-v1-diffusion-20"
    key = {"sampler": "diffusion", "steps": 20, "candidates": 50, "seed": 0, "episodes": 30}
    saved = EvalRun("maze2d-umaze-v1", "sum", 5, 0, True, episodes=[0, 1, 2, 3, 4])
    Progress(bench.OUT / f"{name}.json", key, "cpu", "s1", 0).save(saved)
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    report = json.loads((bench.RESULTS / "maze2d.json").read_text())
    assert "## Unfinished evaluations" in md
    (line,) = [x for x in md.splitlines() if x.startswith(f"- `{name}`")]
    assert "diffusion 20, 50 candidates, seed 0: 5 of 30 episodes saved by 1 part(s)" in line
    assert report["evaluations"] == {}
    assert "## Unfinished evaluations" not in _report_without_parts(bench)


def _report_without_parts(bench) -> str:
    import shutil

    for folder in bench.OUT.glob("*.json.partial"):
        shutil.rmtree(folder)
    bench.write_report()
    return (bench.RESULTS / "maze2d.md").read_text()


def test_the_score_figure_draws_the_headline_set_alone_and_shorter_runs_apart(bench):
    head = "maze2d-medium-v1-goal_inpainting"
    other = "maze2d-medium-v1-goal_inpainting-teacher30000"
    _put(bench, f"{head}-ctm-2", _evaluation("ctm", 2, 150.0, 150, 900.0))
    ctp_1 = _evaluation("ctm", 1, 160.0, 150, 900.0)
    ctp_1["episode_scores"] = [150.0, 170.0] * 15 + [160.0] * 120  # first 30: 160.0 ± 1.86
    _put(bench, f"{head}-ctm-1", ctp_1)
    _put(bench, f"{head}-diffusion-20", _evaluation("diffusion", 20, 155.0, 30, 9000.0))
    one = {"candidates": 1}
    _put(bench, f"{head}-diffusion-5-n1", _evaluation("diffusion", 5, 60.0, 150, 900.0) | one)
    _put(bench, f"{head}-diffusion-1-n1", _evaluation("diffusion", 1, 140.0, 150, 900.0) | one)
    reseeded = _evaluation("diffusion", 2, 1.0, 150, 900.0) | one | {"seed": 1000}
    _put(bench, f"{head}-diffusion-2-n1-seed1000", reseeded)  # not the sweep's start seeds
    for steps in (1, 2):  # a set evaluated at two settings, not the headline: tables only
        _put(bench, f"{other}-ctm-{steps}", _evaluation("ctm", steps, 10.0, 150, 900.0))
    all_results, _ = bench.collect()
    series = bench._score_series(all_results, {head})
    assert series["maze2d-umaze-v1"] == [] and series["maze2d-large-v1"] == []
    assert series["maze2d-medium-v1"] == [
        ("CTP, 50 candidates (ours)", "ctm", "-", [(1, 160.0, 2.0), (2, 150.0, 2.0)]),
        (  # diffusion K = 20 ran 30 episodes: drawn apart, beside CTP's first 30
            "CTP, 50 candidates (ours), first 30 episodes",
            "ctm",
            ":",
            [(1, 160.0, pytest.approx(10 / np.sqrt(29))), (2, 150.0, 0.0)],
        ),
        (
            "diffusion (Heun), 50 candidates (ours), first 30 episodes",
            "diffusion",
            ":",
            [(20, 155.0, 0.0)],
        ),
        (
            "diffusion (Heun), one candidate (ours)",
            "diffusion",
            "--",
            [(1, 140.0, 2.0), (5, 60.0, 2.0)],
        ),
    ]


def test_a_race_on_another_machine_sits_beside_the_first_with_its_own_verdicts(bench, monkeypatch):
    import argparse

    config = json.loads(bench.run_config("cpu", "maze2d-umaze-v1", "goal_inpainting").to_json())
    chosen = "maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02"
    (bench.CHECKPOINTS / chosen).mkdir(parents=True)
    (bench.CHECKPOINTS / chosen / "config.json").write_text(
        json.dumps({"config": config, "created": {}})
    )
    _put(bench, f"{chosen}-latency", _race(ctp_ms=14.0, d20_ms=490.0, c=0.05))
    raced = []

    def fake_race(env_id, run_dir, args):
        raced.append((env_id, Path(run_dir).name))
        return _race(ctp_ms=30.0, d20_ms=1080.0, c=0.05) | {"device": "AMD EPYC (1 threads)"}

    monkeypatch.setattr(bench, "latency_race", fake_race)
    args = argparse.Namespace(
        preset="cpu", paths="goal_inpainting", latency_tag="amd", rerun_latency=False
    )
    bench.race_set("maze2d-umaze-v1", args)
    bench.race_set("maze2d-umaze-v1", args)  # the file is there: not raced again
    assert raced == [("maze2d-umaze-v1", chosen)]
    first = json.loads((bench.OUT / f"{chosen}-latency.json").read_text())
    assert first["latency_ms"]["ctm-1"]["median_ms"] == 14.0  # the first race is kept
    assert json.loads((bench.OUT / f"{chosen}-latency-amd.json").read_text())["device"] == (
        "AMD EPYC (1 threads)"
    )
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    assert (
        "fp32: latency ratio 35.0x (target >= 30x and >= 90 % of 37.2x: met); CTP-1 14.0 ms (target <= 15 ms: met); CPU, commit abcdef0"
        in md
    )
    assert (
        "fp32: latency ratio 36.0x (target >= 30x and >= 90 % of 37.2x: met); CTP-1 30.0 ms (target <= 15 ms: missed by 15.0 ms); AMD EPYC (1 threads), commit abcdef0"
        in md
    )
    assert "CTP-1 30.0 ms, diffusion-20 1080.0 ms, ratio 36.0x" in md
    report = json.loads((bench.RESULTS / "maze2d.json").read_text())
    assert [r["device"] for r in report["latency"][chosen]] == ["CPU", "AMD EPYC (1 threads)"]
    with pytest.raises(SystemExit, match="--latency-tag 'AMD EPYC'"):
        bench.race_path(chosen, "AMD EPYC")
    with pytest.raises(SystemExit, match="maze2d-large-v1: no committed set"):
        bench.race_set("maze2d-large-v1", args)


def test_a_race_that_kept_freed_memory_says_so(bench):
    _put(bench, "maze2d-medium-v1-latency", _race(ctp_ms=12.0, d20_ms=420.0, c=0.05))
    kept = _race(ctp_ms=10.0, d20_ms=400.0, c=0.05) | {"malloc": "freed memory kept"}
    _put(bench, "maze2d-medium-v1-latency-kept", kept)
    bench.write_report()
    md = (bench.RESULTS / "maze2d.md").read_text()
    assert "CTP-1 12.0 ms (target <= 15 ms: met); CPU, commit abcdef0" in md
    assert "CTP-1 10.0 ms (target <= 15 ms: met); CPU, freed memory kept, commit abcdef0" in md


def test_the_latency_figure_draws_each_machine_s_race_with_the_most_settings(bench):
    keys = ("latency_ms", "c", "ratio_20_over_1", "ratio_ceiling")
    intel = _race(ctp_ms=13.0, d20_ms=460.0, c=0.05) | {"device": "Intel"}
    amd = _race(ctp_ms=25.0, d20_ms=900.0, c=0.05) | {"device": "AMD"}
    switches = _race(ctp_ms=20.0, d20_ms=700.0, c=0.05) | {"device": "AMD"}
    two = {k: v for k, v in _race(ctp_ms=12.0, d20_ms=450.0, c=0.05).items() if k in keys}
    switches |= {"two_threads": two, "compiled": two}
    kept = _race(ctp_ms=19.0, d20_ms=690.0, c=0.05) | {"device": "AMD", "two_threads": two}
    chosen = bench._figure_races({"set": [intel, amd, kept, switches]})
    assert chosen == [("set", intel), ("set", switches)]
    assert bench._figure_races({"set": [amd, kept]}) == [("set", kept)]
    assert bench.FIGURE_SETTINGS == ("fp32", "fp32, 2 threads")


def test_the_latency_figure_names_machines_without_the_race_s_thread_count(bench):
    race = _race(ctp_ms=20.0, d20_ms=700.0, c=0.05) | {"device": "AMD EPYC (1 threads)"}
    assert bench._figure_kind(race | {"threads": 1}, "fp32") == "AMD EPYC, fp32, 1 thread"
    assert bench._figure_kind(race, "fp32, 2 threads") == "AMD EPYC, fp32, 2 threads"
    kept = race | {"malloc": "freed memory kept"}
    assert bench._figure_kind(kept, "fp32") == "AMD EPYC, freed memory kept, fp32, 1 thread"
