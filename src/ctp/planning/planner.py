"""The receding-horizon planner (paper Algorithm 2, "CTP Inference") and its diffusion baseline.

Per decision, for E observations at once: draw N candidate plans each (E * N in one batch) from
sigma_max noise with the first state fixed to the observation, denoise them with the CTM student
(`steps` jumps) or with the teacher's Heun solver (the diffusion baseline), score every candidate
with the critic, keep the best per environment, and act with the inverse dynamics on
(s, plan[1]).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from ctp.conditioning import Condition
from ctp.consistency.sampler import Schedule, ctm_sample, ctm_times
from ctp.diffusion.sampler import heun_sample
from ctp.errors import CTPError
from ctp.models import RunModels, load_run, resolve_device

Sampler = Literal["ctm", "diffusion"]


@dataclass
class PlanResult:
    """One decision for E environments (normalised states unless named otherwise).

    candidates (E, N, H, D), values (E, N), best (E,) index, plans (E, H, D) raw states of the
    chosen plans, actions (E, A) raw actions, seconds: wall time of the decision.
    """

    candidates: Tensor
    values: Tensor
    best: Tensor
    plans: np.ndarray
    actions: np.ndarray
    seconds: float


class Planner:
    """Turns observations into actions with a trained run (see module docstring)."""

    def __init__(
        self,
        models: RunModels,
        *,
        sampler: Sampler = "ctm",
        steps: int | None = None,
        candidates: int | None = None,
        schedule: Schedule | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
    ):
        cfg = models.config
        self.models, self.cfg = models, cfg
        self.sampler = sampler
        if sampler == "ctm":
            self.steps = steps if steps is not None else cfg.planner.steps
            if models.student is None:
                raise CTPError("this run has no trained student: train the student stage first")
        elif sampler == "diffusion":
            self.steps = steps if steps is not None else cfg.planner.diffusion_steps
            if models.teacher is None:
                raise CTPError("this run has no trained teacher: train the teacher stage first")
        else:
            raise CTPError(f"unknown sampler {sampler!r}; choose ctm or diffusion")
        if self.steps < 1:
            raise CTPError(f"steps must be at least 1, got {self.steps}")
        for part in ("inverse_dynamics", "critic"):
            if getattr(models, part) is None:
                raise CTPError(f"this run has no trained {part}: train that stage first")
        self.candidates = candidates if candidates is not None else cfg.planner.candidates
        if self.candidates < 1:
            raise CTPError(f"candidates must be at least 1, got {self.candidates}")
        self.schedule = schedule or cfg.planner.schedule
        self.device = torch.device(device)
        for part in ("teacher", "student", "inverse_dynamics", "critic"):
            module = getattr(models, part)
            if module is not None:
                module.to(self.device)
        self.generator = torch.Generator().manual_seed(seed)
        self.action_low, self.action_high = action_low, action_high
        edm = cfg.edm
        self.times = ctm_times(
            self.steps,
            self.schedule,
            sigma_min=edm.sigma_min,
            sigma_max=edm.sigma_max,
            rho=edm.rho,
        )

    @classmethod
    def from_run(cls, run_dir: str | Path, *, device: str = "auto", **kwargs) -> Planner:
        """Load a run folder; keyword options as in __init__ (sampler, steps, candidates, ...)."""
        dev = resolve_device(device)
        return cls(load_run(run_dir, device=dev), device=dev, **kwargs)

    @property
    def nfe_per_decision(self) -> int:
        """Denoiser evaluations per decision: `steps` for CTM, 2K - 1 for Heun with K steps."""
        return self.steps if self.sampler == "ctm" else 2 * self.steps - 1

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    @torch.no_grad()
    def plan(self, observations: np.ndarray, goals: np.ndarray | None = None) -> PlanResult:
        """Plan for observations (E, obs_dim); optional goal states (E, obs_dim) inpainted at H - 1."""
        start = time.perf_counter()
        m, cfg = self.models, self.cfg
        obs = np.asarray(observations, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != m.obs_dim:
            raise CTPError(f"observations must have shape (E, {m.obs_dim}), got {obs.shape}")
        E, N, H, D = obs.shape[0], self.candidates, cfg.data.horizon, m.obs_dim
        s = torch.as_tensor(m.normalizers.states.normalize(obs), device=self.device)  # (E, D)
        last = None
        if goals is not None:
            last = torch.as_tensor(
                m.normalizers.states.normalize(np.asarray(goals, np.float32)), device=self.device
            )
        cond = Condition(s, last).repeat(N)  # (E * N, D)
        x_T = cfg.edm.sigma_max * torch.randn((E * N, H, D), generator=self.generator)
        x_T = x_T.to(self.device)
        clip = cfg.edm.clip_denoised
        if self.sampler == "ctm":
            x = ctm_sample(m.student, x_T, self.times, cond, clip=clip)
        else:
            x = heun_sample(
                m.teacher,
                x_T,
                self.steps,
                sigma_min=cfg.edm.sigma_min,
                sigma_max=cfg.edm.sigma_max,
                rho=cfg.edm.rho,
                cond=cond,
                clip=clip,
            )
        values = m.critic(x).view(E, N)  # (E, N)
        best = values.argmax(dim=1)  # (E,)
        candidates = x.view(E, N, H, D)
        chosen = candidates[torch.arange(E, device=self.device), best]  # (E, H, D)
        a = m.inverse_dynamics(chosen[:, 0], chosen[:, 1])  # (E, A), normalised
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        actions = m.normalizers.actions.unnormalize(a.float().cpu().numpy())
        if self.action_low is not None and self.action_high is not None:
            actions = np.clip(actions, self.action_low, self.action_high)
        plans = m.normalizers.states.unnormalize(chosen.float().cpu().numpy())
        return PlanResult(candidates, values, best, plans, actions, time.perf_counter() - start)

    def act(self, observation: np.ndarray) -> np.ndarray:
        """An action for one observation (obs_dim,) -> (act_dim,), or a batch (E, obs_dim) -> (E, act_dim)."""
        obs = np.asarray(observation, dtype=np.float32)
        if obs.ndim == 1:
            return self.plan(obs[None]).actions[0]
        return self.plan(obs).actions
