from __future__ import annotations

import numpy as np
import pytest

import ctp.data.loading as loading
from ctp.data.d4rl import write_d4rl_file, write_dataset
from ctp.data.info import dataset_info, format_info
from ctp.data.loading import check_dims, detect_format, load_dataset
from ctp.errors import CTPError


def _arrays(N: int = 8) -> dict:
    rng = np.random.default_rng(0)
    return {
        "observations": rng.normal(size=(N, 4)).astype(np.float32),
        "actions": rng.normal(size=(N, 2)).astype(np.float32),
        "rewards": np.arange(N, dtype=np.float32),
        "terminals": np.eye(N, dtype=bool)[3],
        "timeouts": np.eye(N, dtype=bool)[5],
    }


def _one_line(err: pytest.ExceptionInfo, path) -> str:
    message = str(err.value)
    assert "\n" not in message
    assert str(path) in message
    return message


def test_detects_layouts(tmp_path, minari_writer, make_box_episode):
    write_d4rl_file(tmp_path / "flat.hdf5", _arrays())
    root = minari_writer(tmp_path / "m", [make_box_episode(np.random.default_rng(0), 3)])
    (tmp_path / "m" / "data" / "main_data.hdf5").rename(tmp_path / "m" / "data" / "episodes.h5")
    assert detect_format(tmp_path / "flat.hdf5") == "d4rl"
    assert detect_format(tmp_path / "m" / "data" / "episodes.h5") == "minari"  # by content
    minari_writer(tmp_path / "m2", [make_box_episode(np.random.default_rng(0), 3)])
    assert detect_format(tmp_path / "m2") == "minari"
    assert load_dataset(tmp_path / "m2").format == "minari"
    assert load_dataset(tmp_path / "m" / "data" / "episodes.h5").num_transitions == 3
    dataset = load_dataset(tmp_path / "flat.hdf5")
    assert [len(e) for e in dataset.episodes] == [4, 2, 2]
    del root


@pytest.mark.parametrize(
    ("case", "pattern"),
    [
        ("missing", "does not exist"),
        ("not_hdf5", "is not an HDF5 file"),
        ("no_actions", "missing required key 'actions'"),
        (
            "mismatch",
            "mismatched lengths: observations 8, actions 7, rewards 8, terminals 8, timeouts 8",
        ),
        ("nan", r"NaN or inf values in observations \(2\), rewards \(1\)"),
        ("empty", r"is empty \(0 transitions\)"),
    ],
)
def test_bad_input_is_one_line_ctp_error(tmp_path, case, pattern):
    path = tmp_path / f"{case}.hdf5"
    arrays = _arrays()
    if case == "not_hdf5":
        path.write_text("observations,actions\n1,2\n")
    elif case == "no_actions":
        del arrays["actions"]
    elif case == "mismatch":
        arrays["actions"] = arrays["actions"][:7]
    elif case == "nan":
        arrays["observations"][2, 1] = np.nan
        arrays["observations"][6, 0] = np.inf
        arrays["rewards"][0] = -np.inf
    elif case == "empty":
        arrays = {key: value[:0] for key, value in arrays.items()}
    if case not in ("missing", "not_hdf5"):
        write_d4rl_file(path, arrays)
    with pytest.raises(CTPError, match=pattern) as err:
        load_dataset(path)
    _one_line(err, path)


def test_nonfinite_allowed_for_info(tmp_path):
    arrays = _arrays()
    arrays["observations"][2, 1] = np.nan
    arrays["infos/goal"] = np.full((8, 2), np.inf)
    write_d4rl_file(tmp_path / "nan.hdf5", arrays)
    dataset = load_dataset(tmp_path / "nan.hdf5", allow_nonfinite=True)
    assert np.isnan(dataset.episodes[0].observations[2, 1])
    info = dataset_info(tmp_path / "nan.hdf5")
    assert info["nonfinite"] == {"observations": 1, "infos/goal": 16}
    assert "observations 1" in format_info(info)


def test_check_obs_dim_names_file_and_env(tmp_path):
    write_d4rl_file(tmp_path / "d.hdf5", _arrays())
    dataset = load_dataset(tmp_path / "d.hdf5")
    check_dims(dataset, "maze2d-umaze-v1", obs_dim=4)
    with pytest.raises(CTPError) as err:
        check_dims(dataset, "hopper-medium-v2", obs_dim=11)
    assert str(err.value) == (
        f"dataset {tmp_path / 'd.hdf5'} has observation dimension 4 "
        "but environment hopper-medium-v2 expects 11"
    )


def test_env_id_supplies_time_limit(tmp_path, monkeypatch):
    arrays = _arrays(10)
    del arrays["timeouts"]
    arrays["terminals"][:] = False
    write_d4rl_file(tmp_path / "d.hdf5", arrays, {"env_id": "toy-v0"})
    seen = []
    monkeypatch.setattr(loading, "_task_max_steps", lambda env_id: seen.append(env_id) or 4)
    dataset = load_dataset(tmp_path / "d.hdf5")
    assert seen == ["toy-v0"]
    assert [len(e) for e in dataset.episodes] == [4, 4, 2]
    # An explicit limit wins and the table is not consulted.
    assert [len(e) for e in load_dataset(tmp_path / "d.hdf5", max_episode_steps=5).episodes] == [
        5,
        5,
    ]
    assert seen == ["toy-v0"]
    # A caller-given env id fills a file that names none.
    write_d4rl_file(tmp_path / "anon.hdf5", arrays)
    assert load_dataset(tmp_path / "anon.hdf5", env_id="toy-v1").env_id == "toy-v1"
    assert seen[-1] == "toy-v1"


def test_dataset_info_fields(tmp_path):
    write_d4rl_file(tmp_path / "d.hdf5", _arrays())
    write_dataset(tmp_path / "c.hdf5", load_dataset(tmp_path / "d.hdf5", env_id="maze2d-umaze-v1"))
    info = dataset_info(tmp_path / "c.hdf5")
    assert info["format"] == "ctp"
    assert info["path"] == str(tmp_path / "c.hdf5")
    assert info["env_id"] == "maze2d-umaze-v1"
    assert (info["episodes"], info["transitions"]) == (3, 8)
    assert (info["obs_dim"], info["act_dim"]) == (4, 2)
    assert (info["reward_min"], info["reward_max"], info["reward_mean"]) == (0.0, 7.0, 3.5)
    assert (info["episode_length_min"], info["episode_length_max"]) == (2, 4)
    assert info["episode_length_mean"] == pytest.approx(8 / 3)
    assert info["nonfinite"] == {}
    text = format_info(info)
    assert "maze2d-umaze-v1" in text and "transitions" in text
    assert len(text.splitlines()) >= 5
