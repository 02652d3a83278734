"""Pipeline checks, one task per domain: synthetic file -> adapt -> tiny training -> both samplers.

The data are random-action rollouts (`ctp.envs.synthetic`), so every number here is pipeline
check data, never a score. Episodes are capped at EVAL_STEPS steps to keep the file fast.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ctp.config import preset
from ctp.data.loading import load_dataset
from ctp.envs.registry import get_task, task_table
from ctp.envs.synthetic import PIPELINE_NOTE, rollout_dataset
from ctp.eval.workflow import evaluate_run
from ctp.training.train import train

EVAL_STEPS = 4  # environment steps per evaluated episode
CASES = [
    ("hopper-medium-v2", "d4rl"),
    ("hopper-medium-v2", "minari"),
    ("D4RL/pointmaze/umaze-v2", "minari"),
    ("antmaze-medium-play-v2", "d4rl"),
    ("D4RL/antmaze/medium-play-v1", "minari"),
    ("kitchen-mixed-v0", "d4rl"),
    ("D4RL/kitchen/mixed-v2", "minari"),
    ("door-expert-v1", "d4rl"),
    ("door-expert-v1", "minari"),
]


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """Tiny models run fastest on one thread; two threads on a busy 2-core machine crawl."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize(("env_id", "layout"), CASES, ids=[f"{e}-{lay}" for e, lay in CASES])
def test_pipeline_check_trains_and_evaluates_both_samplers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, env_id: str, layout: str
) -> None:
    task = get_task(env_id)
    path = rollout_dataset(
        env_id, episodes=2, max_steps=12, seed=0, layout=layout, out=tmp_path / "data"
    )
    note = load_dataset(path).metadata["note"]
    assert note == PIPELINE_NOTE
    run = train(preset("tiny", env_id), path, tmp_path / "run", progress=False)
    meta = json.loads((run / "config.json").read_text())
    assert (meta["obs_dim"], meta["act_dim"]) == (task.obs_dim, task.act_dim)

    short = dataclasses.replace(task, max_episode_steps=EVAL_STEPS)
    for key, entry in list(task_table().items()):
        if entry is task:
            monkeypatch.setitem(task_table(), key, short)
    for sampler in ("ctm", "diffusion"):
        results, out, png = evaluate_run(
            run,
            episodes=1,
            sampler=sampler,
            steps=1,
            num_envs=1,
            device="cpu",
            plot=False,
            progress=False,
            extra={"note": note},
        )
        assert json.loads(out.read_text())["note"] == PIPELINE_NOTE and png is None
        assert results["env"] == task.name and results["sampler"] == sampler
        assert 1 <= results["episode_lengths"][0] <= EVAL_STEPS
        assert np.isfinite(results["return"]["mean"])
        assert np.isfinite(results["normalized_score"]["mean"])
