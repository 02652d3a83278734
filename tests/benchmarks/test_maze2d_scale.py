"""maze2d_scale.py's retraining of one stage on a finished set: what is copied, what is trained."""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import pytest

SOURCE = "maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02"
STAGE_FILES = [f"{k}.safetensors" for k in ("teacher", "student", "inverse_dynamics", "critic")]


@pytest.fixture
def scale(tmp_path, monkeypatch, load_benchmark):
    import ctp.training.train

    module = load_benchmark("maze2d_scale.py")
    monkeypatch.setattr(module, "CHECKPOINTS", tmp_path / "checkpoints")
    calls = []
    monkeypatch.setattr(ctp.training.train, "train", lambda cfg, *a, **k: calls.append((cfg, a)))
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "maze2d-umaze-v1.hdf5").write_bytes(b"not read: train() is replaced")
    module.calls, module.tmp = calls, tmp_path
    return module


def _finished_source(scale) -> None:
    source = scale.CHECKPOINTS / SOURCE
    source.mkdir(parents=True)
    for name in ["normalizers.json", *STAGE_FILES]:
        (source / name).write_text(f"{name} of the source set")


def _main(scale, monkeypatch, *options: str) -> None:
    argv = ["maze2d_scale.py", "--maze", "umaze", "--teacher-steps", "10000"]
    argv += ["--inverse-dynamics-steps", "20000", "--inverse-dynamics-noise", "0.02"]
    monkeypatch.setattr(sys, "argv", [*argv, *options, "--data-dir", str(scale.tmp / "data")])
    scale.main()


def test_student_steps_retrain_the_student_alone_on_the_finished_set(scale, monkeypatch):
    _finished_source(scale)
    _main(scale, monkeypatch, "--student-steps", "5000")
    run_dir = scale.CHECKPOINTS / f"{SOURCE}-student5000"
    copied = {p.name: p.read_text() for p in run_dir.iterdir()}
    kept = ["normalizers.json", "teacher.safetensors", "inverse_dynamics.safetensors"]
    kept.append("critic.safetensors")
    assert copied == {name: f"{name} of the source set" for name in kept}
    ((cfg, (_, trained_dir)),) = scale.calls
    assert trained_dir == run_dir
    assert cfg.train.student.steps == 5000 and not cfg.ctm.adaptive_dsm
    assert cfg.train.inverse_dynamics.steps == 20000 and cfg.train.inverse_dynamics_noise == 0.02
    assert cfg.train.teacher.steps == 10000
    preset_student = scale.run_config("cpu", "maze2d-umaze-v1", "goal_inpainting").train.student
    assert (cfg.train.student.lr, cfg.train.student.batch_size) == (
        preset_student.lr,
        preset_student.batch_size,
    )


def test_student_steps_need_a_finished_set_and_the_inverse_dynamics_options(
    scale, monkeypatch, capsys
):
    with pytest.raises(SystemExit) as err:
        _main(scale, monkeypatch, "--student-steps", "5000")
    assert err.value.code == 2
    assert f"{SOURCE} is not trained: run without --student-steps first" in capsys.readouterr().err
    argv = ["maze2d_scale.py", "--maze", "umaze", "--teacher-steps", "10000"]
    monkeypatch.setattr(sys, "argv", [*argv, "--student-steps", "5000"])
    with pytest.raises(SystemExit):
        scale.main()
    assert "--student-steps must be positive and needs --inverse-dynamics-steps" in (
        capsys.readouterr().err
    )
    assert scale.calls == [] and not (scale.CHECKPOINTS / f"{SOURCE}-student5000").exists()


def test_absorbing_end_retrains_the_critic_alone(scale, monkeypatch, capsys):
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, "--absorbing-end")
    assert (
        f"{SOURCE} is not trained: run without --absorbing-end and --critic-* first"
        in capsys.readouterr().err
    )
    _finished_source(scale)
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, "--absorbing-end", "--student-steps", "5000")
    assert (
        f"{SOURCE}-student5000 is not trained: run without --absorbing-end and --critic-* first"
        in (capsys.readouterr().err)
    )
    assert scale.calls == []
    _main(scale, monkeypatch, "--absorbing-end")
    run_dir = scale.CHECKPOINTS / f"{SOURCE}-absorbing"
    copied = {p.name: p.read_text() for p in run_dir.iterdir()}
    kept = ["teacher.safetensors", "student.safetensors", "inverse_dynamics.safetensors"]
    assert copied == {name: f"{name} of the source set" for name in kept}  # normalisers refitted
    ((cfg, (_, trained_dir)),) = scale.calls
    assert trained_dir == run_dir and cfg.data.absorbing_end
    preset = scale.run_config("cpu", "maze2d-umaze-v1", "goal_inpainting")
    named = scale.named_base(preset).train.critic
    assert cfg.train.critic == named and cfg.data.gamma == preset.data.gamma


def test_names_count_from_the_committed_sets_training_and_the_preset_is_one_of_them(
    scale, monkeypatch
):
    preset = scale.run_config("cpu", "maze2d-umaze-v1", "goal_inpainting")
    assert preset.train.critic.steps == 50_000 and preset.data.absorbing_end
    assert (preset.ctm.adaptive_dsm, preset.ctm.lambda_dsm) == (False, 0.01)  # U-Maze's own
    _finished_source(scale)
    adaptive = ["--student-steps", "1000", "--student-dsm-weight", "adaptive"]
    weak = ["--student-steps", "1000", "--student-lambda-dsm", "0.01"]
    _main(scale, monkeypatch, "--student-steps", "1000")  # no other option: the named training
    _main(scale, monkeypatch, *adaptive)
    _main(scale, monkeypatch, *weak)
    for variant in ("-adaptivedsm", "-dsm0.01"):
        student_set = scale.CHECKPOINTS / f"{SOURCE}-student1000{variant}"
        for name in STAGE_FILES:
            (student_set / name).write_text(f"{name} of the student set")
    refit = ["--absorbing-end", "--critic-steps", "50000"]
    _main(scale, monkeypatch, *adaptive, *refit)
    _main(scale, monkeypatch, *weak, *refit)
    (fixed, (_, fixed_dir)), _, _, (other, (_, other_dir)), (own, (_, own_dir)) = scale.calls
    assert fixed_dir.name == f"{SOURCE}-student1000" and not fixed.ctm.adaptive_dsm
    assert fixed.ctm.lambda_dsm == 1.0
    assert fixed.train.critic.steps == scale.NAMED_CRITIC_STEPS == 5_000
    assert not fixed.data.absorbing_end
    assert other_dir.name == f"{SOURCE}-student1000-adaptivedsm-absorbing-critic50000"
    assert own_dir.name == f"{SOURCE}-student1000-dsm0.01-absorbing-critic50000"
    assert own.trains_as(preset)  # the set the benchmark's headline rows read
    medium = scale.run_config("cpu", "maze2d-medium-v1", "goal_inpainting")
    medium_like = replace(other, env_id=medium.env_id, train=medium.train, data=medium.data)
    assert medium.ctm.adaptive_dsm and medium_like.trains_as(medium)  # elsewhere the adaptive
    paper = scale.run_config("paper", "maze2d-umaze-v1", "goal_inpainting")
    assert scale.named_base(paper).train.critic == paper.train.critic  # steps only at cpu


def test_critic_options_refit_the_critic_alone_on_the_set_the_others_name(
    scale, monkeypatch, capsys
):
    _finished_source(scale)
    student_set = scale.CHECKPOINTS / f"{SOURCE}-student1000-adaptivedsm"
    student_set.mkdir(parents=True)
    for name in ["normalizers.json", *STAGE_FILES]:
        (student_set / name).write_text(f"{name} of the student set")
    _main(scale, monkeypatch, "--critic-expectile", "0.9")
    student = ["--student-steps", "1000", "--student-dsm-weight", "adaptive"]
    _main(scale, monkeypatch, *student, "--critic-steps", "20000", "--critic-expectile", "0.7")
    (plain, (_, plain_dir)), (refit, (_, refit_dir)) = scale.calls
    assert plain_dir == scale.CHECKPOINTS / f"{SOURCE}-expectile0.9"
    assert (
        refit_dir
        == scale.CHECKPOINTS / f"{SOURCE}-student1000-adaptivedsm-critic20000-expectile0.7"
    )
    kept = ["teacher.safetensors", "student.safetensors", "inverse_dynamics.safetensors"]
    for run_dir, source in ((plain_dir, "source"), (refit_dir, "student")):
        copied = {p.name: p.read_text() for p in run_dir.iterdir()}
        assert copied == {name: f"{name} of the {source} set" for name in kept}
    preset = scale.run_config("cpu", "maze2d-umaze-v1", "goal_inpainting").train
    assert plain.train.critic.steps == scale.NAMED_CRITIC_STEPS
    assert plain.train.critic.lr == preset.critic.lr and plain.train.critic_expectile == 0.9
    assert preset.critic_expectile == 0.5
    assert refit.train.critic.steps == 20000 and refit.train.critic_expectile == 0.7
    assert refit.train.student.steps == 1000 and refit.ctm.adaptive_dsm  # the student set's config
    for bad, needle in (("1.0", "critic_expectile=1.0 must be in (0, 1)"), ("0", "in (0, 1)")):
        with pytest.raises(SystemExit):
            _main(scale, monkeypatch, "--critic-expectile", bad)
        assert needle in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, "--critic-steps", "0")
    assert "--critic-steps 0 must be positive" in capsys.readouterr().err
    assert (
        scale.critic_suffix(None, None) == "" and scale.critic_suffix(5000, None) == "-critic5000"
    )
    assert len(scale.calls) == 2


def test_student_variants_change_the_ctm_settings_and_name_the_run(scale, monkeypatch):
    _finished_source(scale)
    options = ["--student-steps", "1000", "--student-gan-start", "-1", "--student-lr", "3e-4"]
    inner = ["--student-target-inner", "ema"]
    _main(scale, monkeypatch, *options, *inner, "--student-dsm-weight", "adaptive")
    _main(scale, monkeypatch, "--student-steps", "1000", "--student-dsm-weight", "fixed")
    ((cfg, (_, trained_dir)), (fixed, (_, fixed_dir))) = scale.calls
    assert trained_dir == scale.CHECKPOINTS / (
        f"{SOURCE}-student1000-nogan-lr0.0003-innerema-adaptivedsm"
    )
    assert fixed_dir == scale.CHECKPOINTS / f"{SOURCE}-student1000" and not fixed.ctm.adaptive_dsm
    assert (cfg.train.student.steps, cfg.train.student.lr) == (1000, 3e-4)
    assert (cfg.ctm.gan_start_step, cfg.ctm.target_inner, cfg.ctm.adaptive_dsm) == (-1, "ema", True)
    assert scale.student_suffix(300, None, None) == "-gan300"
    assert scale.student_suffix(None, None, None, 0.1, 0.99, True) == "-dsm0.1-mu0.99-adaptivedsm"
    assert scale.student_suffix(None, None, None) == ""


def test_student_variants_need_student_steps(scale, monkeypatch, capsys):
    _finished_source(scale)
    with pytest.raises(SystemExit) as err:
        _main(scale, monkeypatch, "--student-gan-start", "-1")
    assert err.value.code == 2
    assert "the other --student-* options need --student-steps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, "--student-steps", "1000", "--student-lr", "0")
    assert "--student-lr 0 must be positive" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, "--student-steps", "1000", "--student-target-ema", "1")
    assert "--student-target-ema: target_ema=1.0 must be in [0, 1)" in capsys.readouterr().err
    assert scale.calls == []


def _normalizers(return_max: float, state_max: float = 3.0) -> str:
    states = {"kind": "minmax", "min": [0.5] * 4, "max": [state_max] * 4}
    actions = {"kind": "minmax", "min": [-1.0] * 2, "max": [1.0] * 2}
    body = dict(states=states, actions=actions, return_min=0.0, return_max=return_max)
    return json.dumps(body)


REFIT = ["--student-steps", "5000", "--student-dsm-weight", "adaptive", "--absorbing-end"]
REFIT += ["--critic-steps", "50000"]


def _refit_config(scale, monkeypatch):
    """The config and folder of a critic fitted on a finished 5 000-step student's set (the
    chain's last link), the folder left empty: the config a borrowed critic must match."""
    student_set = scale.CHECKPOINTS / f"{SOURCE}-student5000-adaptivedsm"
    student_set.mkdir(parents=True)
    for name in STAGE_FILES:
        (student_set / name).write_text(f"{name} of the student set")
    (student_set / "normalizers.json").write_text(_normalizers(return_max=30.0))
    _main(scale, monkeypatch, *REFIT)
    ((cfg, (_, run_dir)),) = scale.calls
    for path in run_dir.iterdir():
        path.unlink()
    run_dir.rmdir()
    return cfg, run_dir


def test_critic_from_copies_a_critic_trained_the_same_way_but_for_the_student(
    scale, monkeypatch, capsys
):
    refit = REFIT
    cfg, run_dir = _refit_config(scale, monkeypatch)
    student = replace(cfg.train.student, steps=1000)
    headline = scale.CHECKPOINTS / "headline"
    headline.mkdir()
    trained = replace(cfg, train=replace(cfg.train, student=student, device="cpu"))
    (headline / "config.json").write_text(json.dumps({"config": json.loads(trained.to_json())}))
    (headline / "normalizers.json").write_text(_normalizers(return_max=100.0))
    (headline / "critic.safetensors").write_text("the headline critic")

    _main(scale, monkeypatch, *refit, "--critic-from", "headline")
    copied = {p.name: p.read_text() for p in run_dir.iterdir()}
    kept = ["teacher.safetensors", "student.safetensors", "inverse_dynamics.safetensors"]
    assert copied == {name: f"{name} of the student set" for name in kept} | {
        "critic.safetensors": "the headline critic",
        "normalizers.json": _normalizers(return_max=100.0),
    }
    assert scale.calls[-1][0] == cfg
    for path in run_dir.iterdir():
        path.unlink()
    longer = replace(trained.train.teacher, steps=30000)
    teacher_set = replace(trained, train=replace(trained.train, teacher=longer, teacher_ema=0.99))
    (headline / "config.json").write_text(json.dumps({"config": json.loads(teacher_set.to_json())}))
    _main(scale, monkeypatch, *refit, "--critic-from", "headline")  # the critic reads no teacher
    assert (run_dir / "critic.safetensors").read_text() == "the headline critic"
    (headline / "config.json").write_text(json.dumps({"config": json.loads(trained.to_json())}))
    (run_dir / "normalizers.json").write_text(_normalizers(return_max=30.0))
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, *refit, "--critic-from", "headline")
    assert f"{run_dir} already holds normalisers fitted for its own critic" in (
        capsys.readouterr().err
    )
    (run_dir / "normalizers.json").write_text(_normalizers(return_max=100.0))

    other = replace(trained, train=replace(trained.train, critic=replace(cfg.train.critic, lr=1)))
    (headline / "config.json").write_text(json.dumps({"config": json.loads(other.to_json())}))
    twenty = [*refit[:-1], "20000"]
    with pytest.raises(SystemExit) as err:
        _main(scale, monkeypatch, *twenty, "--critic-from", "headline")
    assert err.value.code == 2
    assert (
        f"--critic-from: {headline} was trained with other train.critic.steps, train.critic.lr "
        "than this run" in capsys.readouterr().err
    )
    assert not (
        scale.CHECKPOINTS / f"{SOURCE}-student5000-adaptivedsm-absorbing-critic20000"
    ).exists()
    (headline / "config.json").write_text(json.dumps({"config": json.loads(trained.to_json())}))
    (headline / "normalizers.json").write_text(_normalizers(return_max=100.0, state_max=4.0))
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, *refit, "--critic-from", "headline")
    assert "with other state or action statistics" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, *refit, "--critic-from", "missing")
    assert f"{scale.CHECKPOINTS / 'missing'} is not a set with a trained critic" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, "--critic-from", "headline")
    assert "--critic-from needs --absorbing-end or --critic-*" in capsys.readouterr().err
    assert len(scale.calls) == 3


def test_heads_from_distils_a_student_from_the_teacher_run_beside_another_sets_heads(
    scale, monkeypatch, capsys
):
    refit = REFIT
    cfg, run_dir = _refit_config(scale, monkeypatch)
    teacher_set = scale.CHECKPOINTS / "maze2d-umaze-v1-goal_inpainting"  # the preset's steps
    teacher_set.mkdir()
    (teacher_set / "teacher.safetensors").write_text("the teacher run's teacher")
    (teacher_set / "normalizers.json").write_text(_normalizers(return_max=5.0))
    headline = scale.CHECKPOINTS / "headline"
    headline.mkdir()
    networks = dict(student=replace(cfg.train.student, steps=1000), device="cpu")
    networks |= dict(teacher=replace(cfg.train.teacher, steps=3000))
    trained = replace(cfg, train=replace(cfg.train, **networks))
    (headline / "config.json").write_text(json.dumps({"config": json.loads(trained.to_json())}))
    (headline / "normalizers.json").write_text(_normalizers(return_max=100.0))
    (headline / "critic.safetensors").write_text("the headline critic")
    with pytest.raises(SystemExit) as err:
        _main(scale, monkeypatch, *refit, "--heads-from", "headline")
    assert err.value.code == 2
    assert f"{headline} is not a set with a trained inverse dynamics and critic" in (
        capsys.readouterr().err
    )
    (headline / "inverse_dynamics.safetensors").write_text("the headline inverse dynamics")

    _main(scale, monkeypatch, *refit, "--heads-from", "headline")
    copied = {p.name: p.read_text() for p in run_dir.iterdir()}
    assert copied == {
        "teacher.safetensors": "the teacher run's teacher",
        "inverse_dynamics.safetensors": "the headline inverse dynamics",
        "critic.safetensors": "the headline critic",
        "normalizers.json": _normalizers(return_max=100.0),
    }
    assert scale.calls[-1][0] == cfg and scale.calls[-1][1][1] == run_dir  # trains the student

    for path in run_dir.iterdir():
        path.unlink()
    noisier = replace(trained, train=replace(trained.train, inverse_dynamics_noise=0.05))
    (headline / "config.json").write_text(json.dumps({"config": json.loads(noisier.to_json())}))
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, *refit, "--heads-from", "headline")
    assert "was trained with other train.inverse_dynamics_noise than this run" in (
        capsys.readouterr().err
    )
    (headline / "config.json").write_text(json.dumps({"config": json.loads(trained.to_json())}))
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, *refit, "--heads-from", "headline", "--critic-from", "headline")
    assert "leave out --critic-from" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, "--absorbing-end", "--heads-from", "headline")
    assert "--heads-from needs --student-steps" in capsys.readouterr().err
    (teacher_set / "teacher.safetensors").unlink()
    with pytest.raises(SystemExit):
        _main(scale, monkeypatch, *refit, "--heads-from", "headline")
    assert f"--heads-from: {teacher_set} has no trained teacher" in capsys.readouterr().err
    assert list(run_dir.iterdir()) == [] and len(scale.calls) == 2


def test_the_mazes_own_sets_stay_the_10000_step_teachers_whatever_the_presets_steps(scale):
    own = scale.CHECKPOINTS / "maze2d-large-v1-goal_inpainting"
    assert scale.run_config("cpu", "maze2d-large-v1", "goal_inpainting").train.teacher.steps == (
        30000
    )
    assert scale._teacher_set("cpu", "maze2d-large-v1", "goal_inpainting", 10000) == own
    assert scale._teacher_set("cpu", "maze2d-large-v1", "goal_inpainting", 30000) == (
        scale.CHECKPOINTS / "maze2d-large-v1-goal_inpainting-teacher30000"
    )
    tiny = scale.run_config("tiny", "maze2d-large-v1", "goal_inpainting").train.teacher.steps
    assert scale._teacher_set("tiny", "maze2d-large-v1", "goal_inpainting", tiny) == own
