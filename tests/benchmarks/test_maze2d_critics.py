"""maze2d_critics.py: K critics on a finished set, every other stage copied byte for byte."""

from __future__ import annotations

import json
import sys

import pytest

from helpers import tiny_config

SOURCE = "maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02-absorbing-critic50000"
COPIED = [
    "normalizers.json",
    "teacher.safetensors",
    "student.safetensors",
    "inverse_dynamics.safetensors",
]


@pytest.fixture
def critics(tmp_path, monkeypatch, load_benchmark):
    import ctp.training.train

    module = load_benchmark("maze2d_critics.py")
    monkeypatch.setattr(module, "CHECKPOINTS", tmp_path / "checkpoints")
    calls = []
    monkeypatch.setattr(ctp.training.train, "train", lambda cfg, *a, **k: calls.append((cfg, a, k)))
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "maze2d-umaze-v1.hdf5").write_bytes(b"not read: train() is replaced")
    module.calls, module.tmp = calls, tmp_path
    return module


def _finished_source(critics, ensemble: int = 1) -> None:
    source = critics.CHECKPOINTS / SOURCE
    source.mkdir(parents=True)
    for name in [*COPIED, "critic.safetensors"]:
        (source / name).write_text(f"{name} of the source set")
    cfg = json.loads(tiny_config(2).to_json())
    cfg["heads"]["critic_ensemble"] = ensemble
    (source / "config.json").write_text(json.dumps({"config": cfg, "obs_dim": 4, "act_dim": 2}))


def _main(critics, monkeypatch, *options: str) -> None:
    argv = ["maze2d_critics.py", "--set", SOURCE, *options]
    monkeypatch.setattr(sys, "argv", [*argv, "--data-dir", str(critics.tmp / "data")])
    critics.main()


def test_the_critics_alone_are_fitted_beside_the_source_sets_other_stages(critics, monkeypatch):
    _finished_source(critics)
    _main(critics, monkeypatch, "--members", "5", "--pessimism", "1")
    run_dir = critics.CHECKPOINTS / f"{SOURCE}-critics5-pessimism1"
    copied = {p.name: p.read_text() for p in run_dir.iterdir()}
    assert copied == {name: f"{name} of the source set" for name in COPIED}  # not its critic
    ((cfg, (dataset, trained_dir), options),) = critics.calls
    assert trained_dir == run_dir and options == {"stages": ["critic"]}
    assert dataset == critics.tmp / "data" / "maze2d-umaze-v1.hdf5"
    assert cfg.heads.critic_ensemble == 5 and cfg.planner.critic_pessimism == 1.0
    source = tiny_config(2)
    assert cfg.train == source.train and cfg.data == source.data  # fitted as the one critic was


def test_another_beta_copies_the_members_already_fitted(critics, monkeypatch):
    _finished_source(critics)
    fitted = critics.CHECKPOINTS / f"{SOURCE}-critics5-pessimism1"
    fitted.mkdir(parents=True)
    (fitted / "critic.safetensors").write_text("the five members")
    (critics.CHECKPOINTS / f"{SOURCE}-critics3-pessimism1").mkdir()  # other K: not these
    _main(critics, monkeypatch, "--members", "5", "--pessimism", "0.5")
    run_dir = critics.CHECKPOINTS / f"{SOURCE}-critics5-pessimism0.5"
    assert (run_dir / "critic.safetensors").read_text() == "the five members"
    assert critics.trained_members(SOURCE, 3) is None
    assert critics.calls[0][0].planner.critic_pessimism == 0.5


@pytest.mark.parametrize(
    ("options", "ensemble", "needle"),
    [
        (["--members", "1"], 1, "--members 1 must be at least 2"),
        (["--pessimism", "-1"], 1, "--pessimism -1 must be finite and at least 0"),
        ([], 3, "already has 3 critics"),
    ],
)
def test_bad_options_and_sets_are_refused_before_anything_is_written(
    critics, monkeypatch, capsys, options, ensemble, needle
):
    _finished_source(critics, ensemble)
    with pytest.raises(SystemExit) as err:
        _main(critics, monkeypatch, *options)
    assert err.value.code == 2 and needle in capsys.readouterr().err
    assert critics.calls == [] and len(list(critics.CHECKPOINTS.iterdir())) == 1


def test_an_unfinished_set_is_refused(critics, monkeypatch, capsys):
    (critics.CHECKPOINTS / SOURCE).mkdir(parents=True)
    with pytest.raises(SystemExit):
        _main(critics, monkeypatch)
    assert "is not a finished set (no teacher.safetensors" in capsys.readouterr().err
    assert critics.calls == []


def _validation(scores: list[float], finals: list[list[float]], seed: int = 2000) -> dict:
    arrived = [None if s < 0 else 10 for s in scores]
    return {
        "env": "maze2d-large-v1",
        "sampler": "ctm",
        "steps": 1,
        "candidates": 50,
        "episodes": len(scores),
        "seed": seed,
        "normalized_score": {"mean": sum(scores) / len(scores), "stderr": 1.0},
        "episode_scores": scores,
        "episode_final_states": finals,
        "episode_first_reward_steps": arrived,
        "success_rate": sum(s > 0 for s in scores) / len(scores),
        "git_commit": "abc1234",
        "device": "AMD EPYC (1 threads)",
        "date": "2026-12-18T13:00:00+00:00",
    }


def test_the_beta_report_pairs_each_ensemble_run_with_the_one_critic(critics, monkeypatch):
    from ctp.envs.maze2d import MAZES

    goal = [*MAZES["large"].goal, 0.0, 0.0]
    trap = [5.0, 9.0, 0.0, 0.0]  # the centre of cell (5, 9), far from the goal
    monkeypatch.setattr(critics, "VALIDATION", critics.tmp / "val")
    monkeypatch.setattr(critics, "REPORT", critics.tmp / "val.md")
    critics.VALIDATION.mkdir()
    source = "maze2d-large-v1-goal_inpainting-teacher30000"
    runs = {
        f"{source}-ctm-1-seed2000": _validation([100.0, -2.0, -2.0], [goal, trap, trap]),
        f"{source}-critics5-ctm-1-seed2000-beta1": _validation(
            [110.0, 90.0, -2.0], [goal, goal, trap]
        ),
        f"{source}-critics5-ctm-1-seed3000-beta0": _validation([1.0, 2.0, 3.0], [goal] * 3, 3000),
        f"{source}-ctm-1-n5-seed2000": _validation([50.0, 50.0, 50.0], [goal] * 3)
        | {"candidates": 5},
    }
    for name, r in runs.items():
        (critics.VALIDATION / f"{name}.json").write_text(json.dumps(r))
    critics.write_report()
    rows = [x for x in critics.REPORT.read_text().splitlines() if x.startswith(f"| `{source}`")]
    assert len(rows) == 4
    one, beta1 = (next(x for x in rows if f"| 50 | {c} |" in x) for c in ("1", "5, beta 1"))
    assert "| 2000-2002 | 32.0 ± 1.0 (n=3) | - |" in one
    assert "| 2 (2 in cell (5, 9)) |" in one
    # paired: +10, +92, 0 -> mean 34.0, s.e. std([10, 92, 0]) / sqrt(3)
    assert "| 2000-2002 | 66.0 ± 1.0 (n=3) | +34.0 ± 29.1 | 0.67 | 1 (1 in cell (5, 9)) |" in beta1
    assert "abc1234, AMD EPYC (1 threads), 2026-12-18" in beta1
    seed3000 = next(x for x in rows if "beta 0" in x)
    assert "| not run | 1.00 | 0 |" in seed3000  # no one-critic run on those seeds
    fewer = next(x for x in rows if "| 5 | 1 |" in x)
    assert "| 50.0 ± 1.0 (n=3) | +18.0 ± 34.0 | 1.00 | 0 |" in fewer


def test_a_validation_file_of_another_name_is_refused(critics, monkeypatch):
    monkeypatch.setattr(critics, "VALIDATION", critics.tmp / "val")
    critics.VALIDATION.mkdir()
    (critics.VALIDATION / "set-critics5-ctm-1-seed2000.json").write_text("{}")  # no beta
    with pytest.raises(ValueError, match=r"not a name maze2d_critics\.py reads"):
        critics.validation_rows()
