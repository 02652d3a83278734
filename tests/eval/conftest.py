"""Stand-ins for the evaluation tests: a fake planner, a countdown task and a tiny real planner."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from types import SimpleNamespace

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces

from ctp.envs.registry import TaskInfo
from ctp.planning.planner import PlanResult
from helpers import tiny_models as build_tiny_models


class _Identity:
    def unnormalize(self, x):
        return x


def maze_pd(observations: np.ndarray, target=(1.0, 1.0)) -> np.ndarray:
    """A PD controller towards `target` in D4RL's Maze2D frame: (E, 4) -> actions (E, 2)."""
    q, v = observations[:, :2], observations[:, 2:4]
    return np.clip(2.0 * (np.asarray(target) - q) - 0.5 * v, -1.0, 1.0)


class FakePlanner:
    """Shaped like ctp.planning.Planner; acts with `controller`, plans straight lines.

    Candidates (E, N, H, D) run from the observation to observation + n * 0.1 (candidate n),
    the chosen plan is candidate 0. Records its reseeds, batch sizes and goals.
    """

    def __init__(
        self,
        controller: Callable[[np.ndarray], np.ndarray],
        *,
        candidates: int = 3,
        horizon: int = 5,
        sampler: str = "fake",
        steps: int = 1,
    ):
        self.controller = controller
        self.sampler, self.steps, self.candidates = sampler, steps, candidates
        self.nfe_per_decision = steps
        self.horizon = horizon
        self.device = torch.device("cpu")
        self.models = SimpleNamespace(normalizers=SimpleNamespace(states=_Identity()))
        self.reseeds: list[int] = []
        self.batch_sizes: list[int] = []
        self.goals: list[np.ndarray | None] = []

    def reseed(self, seed: int) -> None:
        self.reseeds.append(seed)

    def plan(self, observations: np.ndarray, goals: np.ndarray | None = None) -> PlanResult:
        obs = np.asarray(observations, dtype=np.float64)
        E, D = obs.shape
        N, H = self.candidates, self.horizon
        self.batch_sizes.append(E)
        self.goals.append(None if goals is None else np.array(goals))
        ramp = np.linspace(0.0, 1.0, H)[None, None, :, None]  # (1, 1, H, 1)
        offset = 0.1 * np.arange(N)[None, :, None, None]  # (1, N, 1, 1)
        plans = obs[:, None, None, :] + ramp * offset  # (E, N, H, D)
        return PlanResult(
            candidates=torch.as_tensor(plans, dtype=torch.float32),
            values=-torch.arange(N, dtype=torch.float32).repeat(E, 1),  # (E, N)
            best=torch.zeros(E, dtype=torch.long),
            plans=plans[:, 0],
            actions=self.controller(obs),
            seconds=1e-3 * (1 + len(self.batch_sizes) % 3),
        )


class CountdownEnv(gymnasium.Env):
    """Reward 1 per step; terminates after 3 + seed % 5 steps; info["success"] from step 5 on."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.length, self.t = 3, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.length = 3 + (seed % 5 if seed is not None else 0)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        assert -1.0 <= float(action[0]) <= 1.0, "actions are clipped to the action space"
        self.t += 1
        return self._obs(), 1.0, self.t >= self.length, False, {"success": self.t >= 5}

    def _obs(self) -> np.ndarray:
        return np.array([float(self.length - self.t), float(self.length)])


def countdown_task(score_mode: str = "sum", domain: str = "locomotion") -> TaskInfo:
    """A TaskInfo for CountdownEnv, truncated at 6 steps, reference scores 0 and 4."""
    return TaskInfo(
        name="countdown-v0",
        domain=domain,
        obs_dim=2,
        act_dim=1,
        max_episode_steps=6,
        ref_min_score=0.0,
        ref_max_score=4.0,
        make_env=CountdownEnv,
        horizon=5,
        stride=1,
        depth=1,
        inference_steps=1,
        score_mode=score_mode,
    )


@pytest.fixture
def fake_planner():
    """The FakePlanner class (call it with a controller)."""
    return FakePlanner


@pytest.fixture
def pd_controller():
    """maze_pd: the PD controller towards the U-maze goal (1, 1)."""
    return maze_pd


@pytest.fixture
def install_task(monkeypatch):
    """install(task) makes ctp.eval.rollout's get_task answer `task` for task.name."""
    import ctp.eval.rollout as rollout

    real = rollout.get_task

    def install(task: TaskInfo) -> TaskInfo:
        monkeypatch.setattr(
            rollout, "get_task", lambda env_id: task if env_id == task.name else real(env_id)
        )
        return task

    return install


@pytest.fixture
def use_countdown(install_task):
    """use(score_mode, domain) installs countdown_task(score_mode, domain) as "countdown-v0"."""
    return lambda score_mode="sum", domain="locomotion": install_task(
        countdown_task(score_mode, domain)
    )


@pytest.fixture
def short_umaze(install_task):
    """Installs maze2d-umaze-v1 with episodes cut to 20 steps (for the slower real planner)."""
    from ctp.envs.registry import get_task

    return install_task(replace(get_task("maze2d-umaze-v1"), max_episode_steps=20))


@pytest.fixture(scope="session")
def tiny_models():
    return build_tiny_models()


@pytest.fixture
def tiny_planner(tiny_models):
    """make(sampler="ctm", **kwargs) -> a real Planner over the untrained tiny models.

    Runs torch on one thread: these batches are tiny, and two threads on a busy 2-core
    machine make every call wait for the other.
    """
    from ctp.planning.planner import Planner

    threads = torch.get_num_threads()
    torch.set_num_threads(1)

    def make(sampler: str = "ctm", **kwargs) -> Planner:
        return Planner(
            tiny_models,
            sampler=sampler,
            action_low=-np.ones(2),
            action_high=np.ones(2),
            **kwargs,
        )

    yield make
    torch.set_num_threads(threads)
