"""The receding-horizon planner (paper Algorithm 2, "CTP Inference") and its diffusion baseline.

Per decision, for E observations at once: draw N candidate plans each (E * N in one batch) from
sigma_max noise with the first state fixed to the observation, denoise them with the CTM student
(`steps` jumps) or with the teacher's Heun solver (the diffusion baseline), score every candidate
with the critic (a critic ensemble's mean, less `pessimism` times its spread), keep the best
per environment, and act with the inverse dynamics on (s, plan[1]).

Switches beside the plain (reference) path: `amp` (bf16 autocast; on by default on CUDA, off by
default on the CPU, where it pays only with bf16 matrix units such as AMX; docs/choices.md),
`compile` (torch.compile of the denoiser, any device) and `cuda_graphs` (the CTM decision
captured once for a fixed (E, N) and replayed, CUDA only; docs/scale-out.md) and `workers`
(the E * N candidates denoised in that many near-equal row chunks on parallel CPU threads: the
networks treat rows independently, so the plans are those of one batch; docs/choices.md). The
noise x_T is always drawn on the CPU generator, so every switch starts from the same
candidates' noise as the plain path.

Noise: by default the (E * N, H, D) noise of a decision comes from the planner's one generator, so
a row's candidates depend on the rows planned beside it. With `plan(..., seeds=[...])` row e's
(N, H, D) noise comes from its own generator seeded with seeds[e], so an environment's plans
depend on its own seed only, whatever the batch (the evaluation passes one seed per episode and
step; see ctp.eval.rollout).
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn

from ctp.conditioning import Condition
from ctp.consistency.sampler import Schedule, ctm_sample, ctm_times
from ctp.diffusion.sampler import heun_sample
from ctp.errors import CTPError
from ctp.models import RunModels, load_run, resolve_device
from ctp.planning.critic import selection_values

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


Decision = tuple[Tensor, Tensor, Tensor, Tensor, Tensor]
"""candidates (E, N, H, D), values (E, N), best (E,), chosen (E, H, D), a (E, A) normalised."""


class _CapturedDecision:
    """One decision function captured as a CUDA graph for fixed input shapes.

    Inputs are copied into static buffers, the graph is replayed, and the static outputs are
    cloned (the next replay overwrites them). Everything between input and output must stay on
    the GPU without a host sync: the CTM sampler, critic, argmax and inverse dynamics do.
    """

    def __init__(self, decide, s: Tensor, last: Tensor | None, x_T: Tensor, warmup: int = 3):
        self.s, self.x_T = s.clone(), x_T.clone()
        self.last = None if last is None else last.clone()
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):  # warm-up off the capture stream (cuBLAS, compile)
            for _ in range(warmup):
                decide(self.s, self.last, self.x_T)
        torch.cuda.current_stream().wait_stream(side)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph):
            self.outputs = decide(self.s, self.last, self.x_T)

    def matches(self, s: Tensor, last: Tensor | None, x_T: Tensor) -> bool:
        same_last = (last is None) == (self.last is None)
        return same_last and s.shape == self.s.shape and x_T.shape == self.x_T.shape

    def __call__(self, s: Tensor, last: Tensor | None, x_T: Tensor) -> Decision:
        self.s.copy_(s)
        self.x_T.copy_(x_T)
        if last is not None:
            self.last.copy_(last)
        self.graph.replay()
        return tuple(o.clone() for o in self.outputs)


def _check_cpu_compiler() -> None:
    """torch.compile on the CPU generates C++: fail early, in one line, where no compiler is."""
    names = [os.environ.get("CXX", ""), "g++", "clang++", "c++"]
    if not any(name and shutil.which(name) for name in names):
        raise CTPError("compile on the CPU needs a C++ compiler (g++ or clang++, or $CXX) on PATH")


@functools.cache
def _worker_pool(workers: int) -> ThreadPoolExecutor:
    """One pool of `workers` threads per process, shared by every planner: threads that another
    planner used a moment ago start warm (per-planner pools cost a Large CTP decision 29 against
    22 ms when two planners alternate, a one-off timing on the AMD machine)."""
    return ThreadPoolExecutor(workers, thread_name_prefix="ctp-planner")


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
        pessimism: float | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
        amp: bool | None = None,
        compile: bool = False,
        cuda_graphs: bool = False,
        workers: int = 1,
    ):
        """amp: bf16 autocast of the decision (None: on CUDA only). compile: torch.compile
        the denoiser (student or teacher) on any device. cuda_graphs: on CUDA with the CTM
        sampler, capture the decision for the first (E, N, goals or not) seen and replay it;
        other shapes run eagerly. Ignored on CPU and for the diffusion sampler (the baseline
        is timed on the plain path). workers: on the CPU, sample the E * N candidates in this
        many row chunks on parallel threads, for one torch thread per worker (eager only;
        measured faster than two intra-op threads for the baseline's 39 evaluations, not for
        one CTP evaluation: docs/choices.md). pessimism: beta of the critic ensemble's
        score mean - beta * std (None: the run's planner config)."""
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
        self.pessimism = cfg.planner.critic_pessimism if pessimism is None else float(pessimism)
        if not 0.0 <= self.pessimism < float("inf"):
            raise CTPError(f"pessimism must be finite and at least 0, got {self.pessimism}")
        if workers < 1:
            raise CTPError(f"workers must be at least 1, got {workers}")
        if workers > 1 and (compile or torch.device(device).type != "cpu"):
            raise CTPError("workers > 1 runs eager on the CPU only: drop compile or the GPU")
        self.workers = workers
        self._pool = _worker_pool(workers) if workers > 1 else None
        self.goal = None  # (obs_dim,): the fixed goal a goal-inpainted Maze2D run plans to
        if cfg.data.goal_inpainting:
            from ctp.envs.maze2d import goal_state

            self.goal = goal_state(cfg.env_id)
        self.device = torch.device(device)
        for part in ("teacher", "student", "inverse_dynamics", "critic"):
            module = getattr(models, part)
            if module is not None:
                module.to(self.device)
        self.generator = torch.Generator().manual_seed(seed)
        self.action_low, self.action_high = action_low, action_high
        on_cuda = self.device.type == "cuda"
        self.amp = on_cuda if amp is None else amp
        self.cuda_graphs = cuda_graphs and on_cuda and sampler == "ctm"
        self.compiled = compile
        denoiser: nn.Module = models.student if sampler == "ctm" else models.teacher
        if compile and self.device.type == "cpu":
            _check_cpu_compiler()
        self._denoiser = torch.compile(denoiser) if compile else denoiser
        self._captured: _CapturedDecision | None = None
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
    def denoiser(self) -> nn.Module:
        """The network a decision evaluates: the student for CTM, the teacher for diffusion
        (compiled when `compile` is on)."""
        return self._denoiser

    @property
    def nfe_per_decision(self) -> int:
        """Denoiser evaluations per decision: `steps` for CTM, 2K - 1 for Heun with K steps."""
        return self.steps if self.sampler == "ctm" else 2 * self.steps - 1

    def reseed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    def _autocast(self):
        if self.amp:
            # No weight-cast cache: a captured graph must not depend on state kept between calls.
            return torch.autocast(self.device.type, dtype=torch.bfloat16, cache_enabled=False)
        return contextlib.nullcontext()

    def _decide(self, s: Tensor, last: Tensor | None, x_T: Tensor) -> Decision:
        """Sample -> critic -> argmax -> inverse dynamics: s (E, D), last (E, D) or None,
        x_T (E * N, H, D) -> Decision. Tensor ops only, on the planner's device."""
        m, cfg = self.models, self.cfg
        E, N, H, D = s.shape[0], self.candidates, cfg.data.horizon, m.obs_dim
        cond = Condition(s, last).repeat(N)  # (E * N, D)
        clip = cfg.edm.clip_denoised
        with self._autocast():
            if self.sampler == "ctm":

                def sample(x_T: Tensor, cond: Condition) -> Tensor:
                    return ctm_sample(self._denoiser, x_T, self.times, cond, clip=clip)

            else:

                def sample(x_T: Tensor, cond: Condition) -> Tensor:
                    return heun_sample(
                        self._denoiser,
                        x_T,
                        self.steps,
                        sigma_min=cfg.edm.sigma_min,
                        sigma_max=cfg.edm.sigma_max,
                        rho=cfg.edm.rho,
                        cond=cond,
                        clip=clip,
                    )

            x = self.in_chunks(sample, x_T, cond)  # (E * N, H, D)
            values = selection_values(m.critic, x, self.pessimism).float().view(E, N)  # (E, N)
            best = values.argmax(dim=1)  # (E,)
            candidates = x.float().view(E, N, H, D)
            chosen = candidates[torch.arange(E, device=x.device), best]  # (E, H, D)
            a = m.inverse_dynamics(chosen[:, 0], chosen[:, 1]).float()  # (E, A), normalised
        return candidates, values, best, chosen, a

    def in_chunks(
        self, fn: Callable[[Tensor, Condition], Tensor], x: Tensor, cond: Condition
    ) -> Tensor:
        """fn(x, cond) for x (B, H, D), computed as `workers` row chunks on the worker threads
        and joined in row order (one call where workers = 1)."""
        if self._pool is None:
            return fn(x, cond)
        B, W = x.shape[0], self.workers
        bounds = [i * B // W for i in range(W + 1)]  # W chunks of B // W or B // W + 1 rows
        rows = [slice(a, b) for a, b in itertools.pairwise(bounds) if b > a]
        # Grad, inference and autocast modes are per thread: each worker takes the caller's.
        inference, grad = torch.is_inference_mode_enabled(), torch.is_grad_enabled()

        def chunk(r: slice) -> Tensor:
            with torch.inference_mode(inference), torch.set_grad_enabled(grad), self._autocast():
                return fn(x[r], cond.rows(r))

        return torch.cat(list(self._pool.map(chunk, rows)))

    def _run(self, s: Tensor, last: Tensor | None, x_T: Tensor) -> Decision:
        """`_decide`, through the captured CUDA graph when that is on and the shapes match."""
        if not self.cuda_graphs:
            return self._decide(s, last, x_T)
        if self._captured is None:
            self._captured = _CapturedDecision(self._decide, s, last, x_T)
        if self._captured.matches(s, last, x_T):
            return self._captured(s, last, x_T)
        return self._decide(s, last, x_T)

    def _noise(self, E: int, seeds: Sequence[int] | None) -> Tensor:
        """x_T = sigma_max * eps, (E * N, H, D) on the CPU: from the planner's generator, or
        with `seeds` (E ints) row e's (N, H, D) block from a generator seeded with seeds[e]."""
        N, H, D = self.candidates, self.cfg.data.horizon, self.models.obs_dim
        sigma_max = self.cfg.edm.sigma_max
        if seeds is None:
            return sigma_max * torch.randn((E * N, H, D), generator=self.generator)
        if len(seeds) != E:
            raise CTPError(f"seeds must hold one int per observation ({E}), got {len(seeds)}")
        rows = [
            torch.randn((N, H, D), generator=torch.Generator().manual_seed(int(seed)))
            for seed in seeds
        ]
        return sigma_max * torch.cat(rows)  # E blocks of (N, H, D) -> (E * N, H, D)

    @torch.inference_mode()
    def plan(
        self,
        observations: np.ndarray,
        goals: np.ndarray | None = None,
        *,
        seeds: Sequence[int] | None = None,
    ) -> PlanResult:
        """Plan for observations (E, obs_dim); optional goal states (E, obs_dim) inpainted at H - 1.

        A run trained with the goal inpainted plans to its maze's fixed goal when `goals` is None.

        seeds: one int per row; when given, row e's candidate noise comes from its own generator
        seeded with seeds[e] (not from the planner's generator), so the row's plan does not
        depend on the other rows of the batch.

        Runs under torch.inference_mode (no autograd bookkeeping per op, about 3 % of a CPU
        decision): the returned tensors are inference tensors, to read, not to train through.
        """
        start = time.perf_counter()
        m = self.models
        obs = np.asarray(observations, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != m.obs_dim:
            raise CTPError(f"observations must have shape (E, {m.obs_dim}), got {obs.shape}")
        s = torch.as_tensor(m.normalizers.states.normalize(obs), device=self.device)  # (E, D)
        last = None
        if goals is None and self.goal is not None:
            goals = np.broadcast_to(self.goal, obs.shape)
        if goals is not None:
            last = torch.as_tensor(
                m.normalizers.states.normalize(np.asarray(goals, np.float32)), device=self.device
            )
        x_T = self._noise(obs.shape[0], seeds)  # (E * N, H, D)
        candidates, values, best, chosen, a = self._run(s, last, x_T.to(self.device))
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
