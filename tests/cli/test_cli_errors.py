"""Every bad input at the command line: one line on stderr, exit status 2, no traceback."""

import h5py
import numpy as np
import pytest

from ctp.cli import main


def run_cli(capsys, *argv):
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


def train_tiny(capsys, dataset, tmp_path):
    """`ctp train maze2d-umaze-v1 --dataset DATASET --out TMP/run --preset tiny`."""
    return run_cli(
        capsys,
        "train",
        "maze2d-umaze-v1",
        "--dataset",
        str(dataset),
        "--out",
        str(tmp_path / "run"),
        "--preset",
        "tiny",
    )


def assert_one_line_error(code, err, *needles):
    assert code == 2
    lines = [x for x in err.strip().splitlines() if x]
    assert len(lines) == 1, err
    assert lines[0].startswith("ctp: error: ")
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def write_d4rl(path, n=50, obs_dim=4, **override):
    arrays = {
        "observations": np.zeros((n, obs_dim), np.float32),
        "actions": np.zeros((n, 2), np.float32),
        "rewards": np.zeros(n, np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": np.zeros(n, bool),
    } | override
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            if v is not None:
                f.create_dataset(k, data=v)
    return path


def test_missing_file(capsys, tmp_path):
    code, _, err = run_cli(capsys, "data", "info", str(tmp_path / "nope.hdf5"))
    assert_one_line_error(code, err, "nope.hdf5")


def test_not_hdf5(capsys, tmp_path):
    bad = tmp_path / "bad.hdf5"
    bad.write_text("not an hdf5 file")
    code, _, err = run_cli(capsys, "data", "info", str(bad))
    assert_one_line_error(code, err, "bad.hdf5")


def test_missing_key(capsys, tmp_path):
    path = write_d4rl(tmp_path / "nokey.hdf5", actions=None)
    code, _, err = run_cli(capsys, "data", "info", str(path))
    assert_one_line_error(code, err, "nokey.hdf5", "actions")


def test_mismatched_lengths(capsys, tmp_path):
    path = write_d4rl(tmp_path / "len.hdf5", rewards=np.zeros(49, np.float32))
    code, _, err = train_tiny(capsys, path, tmp_path)
    assert_one_line_error(code, err, "len.hdf5", "rewards")


def test_nan_values_refused_for_training_and_reported_by_info(capsys, tmp_path):
    obs = np.zeros((50, 4), np.float32)
    obs[3, 1] = np.nan
    path = write_d4rl(tmp_path / "nan.hdf5", observations=obs)
    code, _, err = train_tiny(capsys, path, tmp_path)
    assert_one_line_error(code, err, "nan.hdf5", "observations")
    main(["data", "info", str(path), "--json"])
    assert '"observations": 1' in capsys.readouterr().out


def test_observation_dimension_mismatch(capsys, tmp_path):
    path = write_d4rl(tmp_path / "dim.hdf5", obs_dim=5, observations=np.zeros((50, 5), np.float32))
    code, _, err = train_tiny(capsys, path, tmp_path)
    assert_one_line_error(code, err, "dim.hdf5", "5", "4")


def test_unknown_environment(capsys, tmp_path):
    path = write_d4rl(tmp_path / "ok.hdf5")
    code, _, err = run_cli(
        capsys, "train", "maze2d-umaz-v1", "--dataset", str(path), "--out", str(tmp_path / "run")
    )
    assert_one_line_error(code, err, "maze2d-umaz-v1")
    code, _, err = run_cli(
        capsys, "data", "generate", "maze2d-huge-v1", "--out", str(tmp_path / "x.hdf5")
    )
    assert_one_line_error(code, err, "maze2d-huge-v1")


def test_evaluate_a_folder_that_is_not_a_run(capsys, tmp_path):
    code, _, err = run_cli(capsys, "evaluate", str(tmp_path))
    assert_one_line_error(code, err, str(tmp_path))


def test_unknown_command(capsys):
    code, _, err = run_cli(capsys, "fly")
    assert_one_line_error(code, err, "fly")


def test_dry_run_prints_the_resolved_config(capsys, tmp_path):
    main(
        [
            "train",
            "maze2d-umaze-v1",
            "--dataset",
            str(tmp_path / "absent.hdf5"),
            "--out",
            str(tmp_path / "run"),
            "--preset",
            "paper",
            "--dry-run",
        ]
    )
    out = capsys.readouterr().out
    assert '"horizon": 32' in out and '"stride": 15' in out and '"lr": 0.0002' in out
    assert not (tmp_path / "run").exists()


def test_data_info_json_keys(capsys, umaze_dataset):
    import json

    main(["data", "info", str(umaze_dataset), "--json"])
    info = json.loads(capsys.readouterr().out)
    assert {"format", "episodes", "transitions", "obs_dim", "act_dim"} <= info.keys()
    assert info["obs_dim"] == 4 and info["act_dim"] == 2 and info["transitions"] == 6000


def test_action_dimension_mismatch(capsys, tmp_path):
    path = write_d4rl(tmp_path / "act.hdf5", actions=np.zeros((50, 3), np.float32))
    code, _, err = train_tiny(capsys, path, tmp_path)
    assert_one_line_error(code, err, "act.hdf5", "action dimension 3", "expects 2")


def test_a_reader_that_closes_the_pipe_early_gets_no_error():
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "ctp", "envs"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.close()  # the reader goes away before the table is printed (`ctp envs | head -0`)
    stderr = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0, stderr
    assert "error" not in stderr and "Traceback" not in stderr


@pytest.mark.parametrize(
    ("flag", "value", "needle"),
    [
        ("--inverse-dynamics-relative", "5", "need 0 <= relative <= target dims <= 4"),
        ("--inverse-dynamics-noise", "-0.1", "inverse_dynamics_noise must be 0 or more"),
        ("--critic-expectile", "1.5", "--critic-expectile 1.5 must be in (0, 1)"),
        ("--critic-ensemble", "0", "--critic-ensemble 0 must be at least 1"),
    ],
)
def test_training_switches_are_checked_before_the_teacher_trains(
    capsys, tmp_path, umaze_dataset, flag, value, needle
):
    argv = ["train", "maze2d-umaze-v1", "--dataset", str(umaze_dataset)]
    argv += ["--out", str(tmp_path / "run"), "--preset", "tiny", flag, value]
    code, _, err = run_cli(capsys, *argv)
    assert_one_line_error(code, err, needle)
    assert not (tmp_path / "run" / "teacher.safetensors").exists()
    assert not (tmp_path / "run" / "state").exists()


def test_training_switches_reach_the_resolved_config(capsys, tmp_path):
    import json

    argv = ["train", "maze2d-umaze-v1", "--dataset", str(tmp_path / "absent.hdf5")]
    argv += ["--out", str(tmp_path / "run"), "--dry-run"]
    argv += ["--inverse-dynamics-relative", "2", "--inverse-dynamics-target-dims", "2"]
    main([*argv, "--inverse-dynamics-noise", "0.05", "--critic-expectile", "0.9"])
    cfg = json.loads(capsys.readouterr().out)
    assert cfg["heads"]["critic_ensemble"] == 1  # the presets' one critic
    main([*argv, "--critic-expectile", "0.9", "--critic-ensemble", "5"])
    assert json.loads(capsys.readouterr().out)["heads"]["critic_ensemble"] == 5
    assert cfg["train"]["critic_expectile"] == 0.9
    assert cfg["heads"]["inverse_dynamics_relative"] == 2
    assert cfg["heads"]["inverse_dynamics_target_dims"] == 2
    assert cfg["train"]["inverse_dynamics_noise"] == 0.05


def test_compile_without_a_cpp_compiler(capsys, tmp_path, umaze_dataset, monkeypatch):
    from ctp.training.train import train
    from helpers import tiny_config

    run = train(tiny_config(2), umaze_dataset, tmp_path / "run", progress=False)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))  # no g++, clang++ or c++ on it
    monkeypatch.delenv("CXX", raising=False)
    args = ["evaluate", str(run), "--episodes", "1", "--device", "cpu", "--compile"]
    code, _, err = run_cli(capsys, *args, "--no-plot", "--no-progress")
    assert_one_line_error(code, err, "C++ compiler")
    assert not (run / "eval-ctm-1.json").exists()  # nothing written


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--workers", "0"], "workers must be at least 1"),
        (["--workers", "2", "--compile"], "eager"),
        (["--critic-pessimism", "-1"], "pessimism must be finite and at least 0, got -1.0"),
    ],
)
def test_bad_planner_options_are_one_line_errors(capsys, tmp_path, umaze_dataset, extra, message):
    from ctp.training.train import train
    from helpers import tiny_config

    run = train(tiny_config(2), umaze_dataset, tmp_path / "run", progress=False)
    args = ["evaluate", str(run), "--episodes", "1", "--device", "cpu", *extra]
    code, _, err = run_cli(capsys, *args, "--no-plot", "--no-progress")
    assert_one_line_error(code, err, message)
    assert not (run / "eval-ctm-1.json").exists()  # nothing written
