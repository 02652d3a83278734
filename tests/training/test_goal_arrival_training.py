"""A run trained on DV's goal-arrival paths records them and fits its critic to -(steps to go)."""

import dataclasses
import json

import numpy as np
import pytest

from ctp.config import with_paths
from ctp.data.episodes import goal_arrival_paths, join_timeout_episodes
from ctp.data.loading import load_dataset
from ctp.errors import CTPError
from ctp.models import load_run
from ctp.training.train import train, training_windows
from helpers import tiny_config


def test_training_on_goal_arrival_paths(tmp_path, umaze_dataset):
    cfg = with_paths(tiny_config(2), "goal_arrivals")
    run = train(cfg, umaze_dataset, tmp_path / "run", progress=False)
    assert load_run(run).config.data == cfg.data
    paths = goal_arrival_paths(join_timeout_episodes(load_dataset(umaze_dataset)))
    longest = max(len(p) for p in paths.episodes)
    norms = json.loads((run / "normalizers.json").read_text())
    # R_k = -(steps from k to the arrival): 0 at an arrival, -(longest - 1) at the longest start.
    assert norms["return_max"] == 0.0
    assert norms["return_min"] == -(longest - 1)


def test_a_run_written_before_the_paths_switch_or_on_another_device_resumes(
    tmp_path, umaze_dataset
):
    cfg = tiny_config(2)
    run = train(cfg, umaze_dataset, tmp_path / "run", progress=False)
    meta = json.loads((run / "config.json").read_text())
    for key in ("paths", "reward_offset", "max_path_length"):
        del meta["config"]["data"][key]  # as in the checkpoints committed before these fields
    (run / "config.json").write_text(json.dumps(meta))
    assert train(cfg, umaze_dataset, run, progress=False) == run
    elsewhere = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, device="auto"))
    assert train(elsewhere, umaze_dataset, run, progress=False) == run  # the device may change
    with pytest.raises(CTPError, match="different configuration"):
        train(with_paths(cfg, "goal_arrivals"), umaze_dataset, run, progress=False)


def test_the_inverse_dynamics_may_keep_the_uncut_episodes(umaze_dataset):
    dataset = load_dataset(umaze_dataset)
    data = with_paths(tiny_config(2), "goal_arrivals").data
    windows, id_windows = training_windows(data, dataset)
    assert id_windows is windows
    uncut = dataclasses.replace(data, inverse_dynamics_data="episodes")
    windows, id_windows = training_windows(uncut, dataset)
    paths = goal_arrival_paths(join_timeout_episodes(dataset))
    assert windows.num_windows == paths.num_transitions < dataset.num_transitions
    assert id_windows.num_windows == dataset.num_transitions
    np.testing.assert_array_equal(id_windows.actions, dataset.concatenated("actions"))
    # Without goal-arrival paths there is one set of windows whatever the switch says.
    plain = dataclasses.replace(tiny_config(2).data, inverse_dynamics_data="episodes")
    windows, id_windows = training_windows(plain, dataset)
    assert id_windows is windows
