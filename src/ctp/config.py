"""Typed run configuration and the named presets (`paper`, `cpu`, `demo`, `tiny`).

A run's resolved `RunConfig` is saved as `config.json` in its folder and rebuilds every model.
Presets are Python: each writes only what it changes from the paper's values, and
docs/presets.md says why.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass, field, replace
from typing import Literal

from ctp.consistency.loss import CTMConfig
from ctp.diffusion.precond import EDMConfig
from ctp.errors import CTPError
from ctp.nets.transformer import TransformerConfig

PresetName = Literal["paper", "cpu", "demo", "tiny"]


@dataclass(frozen=True)
class DataConfig:
    """How training windows are cut from the dataset."""

    horizon: int = 32
    """H, states per plan (paper appendix, per domain)."""
    stride: int = 15
    """M, environment steps between planned states (paper appendix, per domain)."""
    gamma: float = 0.99
    """Discount of the critic's Monte-Carlo return R_k."""
    normalizer: Literal["minmax", "gaussian"] = "minmax"
    """State normalisation: min-max to [-1, 1] (EDM sigma_data 0.5) or Gaussian."""
    goal_inpainting: bool = False
    """Also inpaint the last planned state: the window's at training, the goal's when planning."""
    join_timeouts: bool = False
    """Join episodes cut by timeouts into one (Maze2D data is one continuous trajectory)."""
    paths: Literal["episodes", "goal_arrivals"] = "episodes"
    """Training paths: the episodes, or DV's Maze2D paths ending at each goal arrival."""
    reward_offset: float = 0.0
    """Added to every reward before the critic's return (DV's Maze2D: -1, with gamma 1)."""
    absorbing_end: bool = False
    """Critic's return: each Maze2D episode's last state keeps earning its reward after the end."""
    max_path_length: int = 800
    """Longest goal-arrival path kept, in steps (DV's default)."""
    inverse_dynamics_data: Literal["paths", "episodes"] = "paths"
    """Inverse-dynamics windows: from the training paths, or the uncut episodes (DV's policy data)."""


@dataclass(frozen=True)
class StageConfig:
    """Optimisation of one training stage."""

    steps: int
    """Gradient steps."""
    lr: float
    """Adam learning rate."""
    batch_size: int = 128
    """Windows per step (paper: 128)."""


@dataclass(frozen=True)
class HeadsConfig:
    """Sizes of the small networks around the planner."""

    inverse_dynamics_hidden: int = 512
    """Hidden width of the inverse-dynamics MLP."""
    inverse_dynamics_layers: int = 3
    """Hidden layers of the inverse-dynamics MLP."""
    inverse_dynamics_relative: int = 0
    """Leading state dims (positions) the inverse dynamics sees as s_{k+M} - s_k only (DV's rebase)."""
    inverse_dynamics_target_dims: int = 0
    """Leading dims of s_{k+M} the inverse dynamics reads (Maze2D 2: the position only; 0: all)."""
    critic_hidden: int = 256
    """Hidden width of the critic MLP."""
    critic_layers: int = 2
    """Hidden layers of the critic MLP."""
    critic_ensemble: int = 1
    """Critics fitted side by side from their own initialisations (1: the paper's one critic)."""
    discriminator_hidden: int = 256
    """Hidden width of the GAN discriminator."""

    def __post_init__(self) -> None:
        if self.critic_ensemble < 1:
            raise ValueError(f"critic_ensemble={self.critic_ensemble} must be at least 1")


@dataclass(frozen=True)
class TrainConfig:
    """Stage budgets and bookkeeping (paper appendix: Adam, batch 128, 1e6 steps)."""

    teacher: StageConfig = StageConfig(steps=1_000_000, lr=2e-4)
    """EDM teacher D_phi (paper: lr 2e-4)."""
    student: StageConfig = StageConfig(steps=1_000_000, lr=8e-6)
    """CTM student G_theta (paper: lr 8e-6)."""
    inverse_dynamics: StageConfig = StageConfig(steps=200_000, lr=3e-4)
    """Inverse dynamics h (paper: lr 3e-4; steps not given, DV's 200k)."""
    critic: StageConfig = StageConfig(steps=200_000, lr=3e-4)
    """Critic V (paper: lr 3e-4; steps not given, DV's 200k)."""
    teacher_ema: float = 0.999
    """EMA decay of the teacher weights used for sampling and distillation."""
    student_ema: float = 0.999
    """EMA decay of the student weights used for sampling (separate from the CTM target)."""
    ema_rampup: float = 0.05
    """EDM's EMA ramp-up: the half-life is at most this share of the steps so far (0 disables)."""
    compile: bool = False
    """torch.compile the teacher's and student's training forward (docs/scale-out.md)."""
    grad_clip: float = 1.0
    """Gradient-norm clip for every stage (0 disables)."""
    checkpoint_every: int = 5_000
    """Steps between resumable training-state checkpoints."""
    log_every: int = 100
    """Steps between lines in metrics.jsonl (each line: every metric's mean over those steps)."""
    seed: int = 0
    """Seed of data sampling, noise and initialisation."""
    device: str = "auto"
    """"auto" (CUDA when present), "cpu" or "cuda[:i]"."""
    amp: bool = True
    """bf16 autocast on CUDA (ignored on CPU)."""
    inverse_dynamics_noise: float = 0.0
    """Std of Gaussian noise on the normalised s_{k+M} while training the inverse dynamics."""
    inverse_dynamics_seed: int | None = None
    """Seed of the inverse-dynamics stage alone (None: `seed`), to retrain it with another draw."""
    critic_expectile: float = 0.5
    """tau of the critic's expectile loss: 0.5 is the paper's MSE, above it leans to high returns."""

    def __post_init__(self) -> None:
        if not 0.0 < self.critic_expectile < 1.0:
            raise ValueError(f"critic_expectile={self.critic_expectile} must be in (0, 1)")

    def seed_of(self, stage: str) -> int:
        """The seed a stage trains with: `inverse_dynamics_seed` for that stage when set."""
        if stage == "inverse_dynamics" and self.inverse_dynamics_seed is not None:
            return self.inverse_dynamics_seed
        return self.seed


@dataclass(frozen=True)
class PlannerConfig:
    """Inference settings (paper Algorithm 2)."""

    candidates: int = 50
    """N candidate plans per decision, scored by the critic."""
    steps: int = 1
    """CTM jumps per plan (paper: 1 for Maze2D, 2 elsewhere)."""
    schedule: Literal["karras", "uniform"] = "karras"
    """CTM jump times: Karras grid or the paper's t_n = n/N t_N."""
    diffusion_steps: int = 20
    """Heun steps K of the diffusion baseline (2K - 1 evaluations)."""
    critic_pessimism: float = 0.0
    """beta in the plans' score mean - beta * std over a critic ensemble (0: the members' mean)."""

    def __post_init__(self) -> None:
        if not self.critic_pessimism >= 0.0 or math.isinf(self.critic_pessimism):
            raise ValueError(f"critic_pessimism={self.critic_pessimism} must be finite and >= 0")


@dataclass(frozen=True)
class RunConfig:
    """Everything a run needs; saved as config.json."""

    env_id: str
    """D4RL task id, e.g. maze2d-umaze-v1."""
    preset: str = "paper"
    """Preset this configuration started from."""
    data: DataConfig = field(default_factory=DataConfig)
    model: TransformerConfig = field(default_factory=TransformerConfig)
    edm: EDMConfig = field(default_factory=EDMConfig)
    ctm: CTMConfig = field(default_factory=CTMConfig)
    heads: HeadsConfig = field(default_factory=HeadsConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> RunConfig:
        return _from_dict(cls, json.loads(text))

    def trains_as(self, other: RunConfig) -> bool:
        """Whether a run folder written with this config resumes under `other`: the same in
        every field but the device, which is where a run trains, not what it trains."""
        return replace(self, train=replace(self.train, device=other.train.device)) == other


def _from_dict(cls, data):
    """Rebuild a (nested) frozen dataclass from asdict() output."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value, hint = data[f.name], hints[f.name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            value = _from_dict(hint, value)
        elif isinstance(hint, types.UnionType) and isinstance(value, dict):
            raise TypeError(f"cannot rebuild union field {f.name}")
        kwargs[f.name] = value
    return cls(**kwargs)


def preset(name: str, env_id: str) -> RunConfig:
    """The named preset for a task: the paper's per-domain H, M, depth and steps, then scaled."""
    from ctp.envs.registry import get_task

    task = get_task(env_id)
    base = RunConfig(
        env_id=task.name,
        preset=name,
        data=DataConfig(
            horizon=task.horizon,
            stride=task.stride,
            gamma=task.gamma,
            # Maze2D plans to the goal: per-target episodes, last state inpainted, and the
            # critic's return goes on past each episode's end (docs/choices.md).
            goal_inpainting=task.domain == "maze2d",
            absorbing_end=task.domain == "maze2d",
        ),
        model=TransformerConfig(depth=task.depth),
        # Maze2D's inverse dynamics learns from targets a little off the data, as the planner's
        # s_{k+M} are, by the task's measured amount (docs/choices.md, "Maze2D inverse
        # dynamics, measured"); 0 elsewhere.
        train=TrainConfig(inverse_dynamics_noise=task.inverse_dynamics_noise),
        planner=PlannerConfig(steps=task.inference_steps),
    )
    if name == "paper":
        return base
    if name == "cpu":
        return _cpu(base, task.cpu_lambda_dsm, task.cpu_teacher_steps)
    if name == "demo":
        return _demo(base, maze2d=task.domain == "maze2d")
    if name == "tiny":
        return _tiny(base)
    raise CTPError(f"unknown preset {name!r}; choose one of paper, cpu, demo, tiny")


def with_paths(cfg: RunConfig, paths: Literal["episodes", "goal_arrivals"]) -> RunConfig:
    """Train on the episodes, or on DV's Maze2D goal-arrival paths with rewards r - 1 and gamma 1.

    The two come with their own critic targets: the task's discounted return of the raw rewards,
    or DV's R_k = -(steps to the goal arrival) (docs/choices.md, "Maze2D training paths"), and
    with their own goal handling: the preset's (on Maze2D the per-target episodes with the last
    state inpainted, except in `demo`), or DV's (the joined trajectory, no goal input).
    """
    from ctp.envs.registry import get_task

    task = get_task(cfg.env_id)
    if paths == "goal_arrivals" and task.domain != "maze2d":
        raise CTPError(
            f"goal_arrivals paths need Maze2D's 0/1 goal reward; {task.name} is a {task.domain} task"
        )
    if paths == "goal_arrivals":  # DV's recipe: cut the joined trajectory, no goal input
        data = replace(
            cfg.data,
            paths=paths,
            reward_offset=-1.0,
            gamma=1.0,
            join_timeouts=True,
            goal_inpainting=False,
            absorbing_end=False,
        )
    elif paths == "episodes":  # the preset's own goal handling (the paper's for other names)
        known = cfg.preset in ("paper", "cpu", "demo", "tiny")
        own = preset(cfg.preset if known else "paper", cfg.env_id).data
        data = replace(
            cfg.data,
            paths=paths,
            reward_offset=0.0,
            gamma=task.gamma,
            join_timeouts=own.join_timeouts,
            goal_inpainting=own.goal_inpainting,
            absorbing_end=own.absorbing_end,
        )
    else:
        raise CTPError(f"unknown paths {paths!r}; choose episodes or goal_arrivals")
    return replace(cfg, data=data)


def check_maze2d_switches(cfg: RunConfig) -> None:
    """Refuse, in one line, the data switches that only Maze2D's fixed goal gives a meaning to."""
    from ctp.envs.registry import get_task

    task = get_task(cfg.env_id)
    if cfg.data.absorbing_end and cfg.data.gamma >= 1.0:
        raise CTPError(
            f"data.absorbing_end needs data.gamma < 1 (got {cfg.data.gamma:g}): the return of "
            "an absorbing end would be infinite"
        )
    if task.domain == "maze2d":
        return
    if cfg.data.absorbing_end:
        raise CTPError(
            f"data.absorbing_end is for Maze2D's per-target episodes only, not {task.name} "
            "(an episode that ends in a terminal state earns nothing after it)"
        )
    if cfg.data.paths == "goal_arrivals":
        raise CTPError(f"data.paths goal_arrivals is for Maze2D only, not {task.name}")
    if cfg.data.goal_inpainting:
        raise CTPError(f"data.goal_inpainting is for Maze2D only, not {task.name}")


def _cpu(base: RunConfig, lambda_dsm: float | None, teacher_steps: int | None) -> RunConfig:
    """About an hour per maze on 2 CPU cores, Large longer (docs/presets.md); the student's DSM
    loss weighted adaptively, or by the task's fixed `lambda_dsm`, and the teacher trained
    10 000 steps, or the task's `teacher_steps`, where that was measured to plan better."""
    adaptive = dict(adaptive_dsm=True) if lambda_dsm is None else dict(lambda_dsm=lambda_dsm)
    return replace(
        base,
        model=replace(base.model, d_model=96),
        edm=replace(base.edm, high_noise_fraction=0.5),
        ctm=replace(CTMConfig(), num_bins=12, max_heun_steps=11, gan_start_step=700, **adaptive),
        train=replace(
            base.train,
            teacher=StageConfig(steps=teacher_steps or 10_000, lr=3e-4, batch_size=128),
            student=StageConfig(steps=1_000, lr=1e-4, batch_size=64),
            inverse_dynamics=StageConfig(steps=20_000, lr=1e-3, batch_size=256),
            critic=StageConfig(steps=50_000, lr=1e-3, batch_size=256),
            checkpoint_every=500,
        ),
    )


def _demo(base: RunConfig, *, maze2d: bool) -> RunConfig:
    """About five minutes of training on 2 CPU cores, for `ctp demo` (docs/presets.md).

    At this budget the Maze2D planner keeps the first-state-only setting on the joined
    trajectory: with the goal inpainted it scored far lower (docs/choices.md), and its critic's
    return stops at the trajectory's end. Its inverse dynamics trains on the data's own targets
    (no noise), as when its score was measured.
    """
    return replace(
        base,
        data=replace(base.data, goal_inpainting=False, join_timeouts=maze2d, absorbing_end=False),
        model=replace(base.model, d_model=64),
        edm=replace(base.edm, high_noise_fraction=0.5),
        ctm=replace(CTMConfig(), num_bins=12, max_heun_steps=11, gan_start_step=400),
        heads=replace(base.heads, inverse_dynamics_hidden=256),
        train=replace(
            base.train,
            teacher=StageConfig(steps=3_000, lr=5e-4, batch_size=64),
            student=StageConfig(steps=600, lr=2e-4, batch_size=64),
            inverse_dynamics=StageConfig(steps=2_000, lr=1e-3, batch_size=256),
            critic=StageConfig(steps=2_000, lr=1e-3, batch_size=256),
            checkpoint_every=500,
            log_every=50,
            inverse_dynamics_noise=0.0,
        ),
    )


def _tiny(base: RunConfig) -> RunConfig:
    """Seconds, for tests and CI: every code path runs, nothing is learned."""
    return replace(
        base,
        model=TransformerConfig(d_model=32, heads=2, depth=1, mlp_ratio=2.0),
        ctm=replace(CTMConfig(), num_bins=8, max_heun_steps=3, gan_start_step=4),
        heads=HeadsConfig(
            inverse_dynamics_hidden=32,
            inverse_dynamics_layers=1,
            critic_hidden=32,
            critic_layers=1,
            discriminator_hidden=32,
        ),
        train=replace(
            base.train,
            teacher=StageConfig(steps=12, lr=1e-3, batch_size=8),
            student=StageConfig(steps=12, lr=1e-3, batch_size=8),
            inverse_dynamics=StageConfig(steps=12, lr=1e-3, batch_size=8),
            critic=StageConfig(steps=12, lr=1e-3, batch_size=8),
            checkpoint_every=5,
            log_every=2,
        ),
        planner=replace(base.planner, candidates=4, diffusion_steps=3),
    )
