"""Builders: a RunConfig plus data dimensions -> the four networks, and a run folder -> loaded models."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from ctp.config import RunConfig
from ctp.consistency.discriminator import PlanDiscriminator
from ctp.consistency.precond import CTMPrecond
from ctp.data.normalize import normalizer_from_state_dict
from ctp.diffusion.precond import EDMPrecond
from ctp.errors import CTPError
from ctp.nets.transformer import PlanTransformer
from ctp.planning.critic import Critic, CriticEnsemble
from ctp.planning.inverse_dynamics import InverseDynamics

STAGES = ("teacher", "student", "inverse_dynamics", "critic")


def build_teacher(cfg: RunConfig, obs_dim: int) -> EDMPrecond:
    net = PlanTransformer(obs_dim, cfg.data.horizon, cfg.model, s_embedding=False)
    return EDMPrecond(net, cfg.edm)


def build_student(cfg: RunConfig, obs_dim: int, teacher: EDMPrecond | None = None) -> CTMPrecond:
    net = PlanTransformer(obs_dim, cfg.data.horizon, cfg.model, s_embedding=True)
    if teacher is not None:
        return CTMPrecond.from_teacher(teacher, net)
    return CTMPrecond(net, cfg.edm)


def build_inverse_dynamics(cfg: RunConfig, obs_dim: int, act_dim: int) -> InverseDynamics:
    h = cfg.heads
    return InverseDynamics(
        obs_dim,
        act_dim,
        h.inverse_dynamics_hidden,
        h.inverse_dynamics_layers,
        relative=h.inverse_dynamics_relative,
        target_dims=h.inverse_dynamics_target_dims,
    )


def build_critic(cfg: RunConfig, obs_dim: int) -> Critic | CriticEnsemble:
    h = cfg.heads
    if h.critic_ensemble > 1:
        return CriticEnsemble(
            obs_dim, cfg.data.horizon, h.critic_hidden, h.critic_layers, h.critic_ensemble
        )
    return Critic(obs_dim, cfg.data.horizon, h.critic_hidden, h.critic_layers)


def build_discriminator(cfg: RunConfig, obs_dim: int) -> PlanDiscriminator:
    return PlanDiscriminator(obs_dim, cfg.data.horizon, cfg.heads.discriminator_hidden)


def resolve_device(name: str) -> torch.device:
    """ "auto" -> CUDA when available, else CPU; anything else as given."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise CTPError(f"device {name!r} was asked for but CUDA is not available")
    return torch.device(name)


@dataclass
class Normalizers:
    """State and action normalizers plus the critic's return scaling to [-1, 1]."""

    states: object
    actions: object
    return_min: float
    return_max: float

    def normalize_returns(self, r):
        span = max(self.return_max - self.return_min, 1e-8)
        return 2 * (r - self.return_min) / span - 1

    def state_dict(self) -> dict:
        return {
            "states": self.states.state_dict(),
            "actions": self.actions.state_dict(),
            "return_min": self.return_min,
            "return_max": self.return_max,
        }

    @classmethod
    def from_state_dict(cls, d: dict) -> Normalizers:
        return cls(
            normalizer_from_state_dict(d["states"]),
            normalizer_from_state_dict(d["actions"]),
            float(d["return_min"]),
            float(d["return_max"]),
        )


@dataclass
class RunModels:
    """Everything a planner needs from a run folder."""

    config: RunConfig
    obs_dim: int
    act_dim: int
    normalizers: Normalizers
    teacher: EDMPrecond | None
    student: CTMPrecond | None
    inverse_dynamics: InverseDynamics | None
    critic: Critic | CriticEnsemble | None


def read_run_config(run_dir: Path) -> tuple[RunConfig, dict]:
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise CTPError(f"{run_dir} is not a ctp run folder (no config.json)")
    meta = json.loads(path.read_text())
    try:
        return RunConfig.from_json(json.dumps(meta["config"])), meta
    except (ValueError, TypeError) as err:
        raise CTPError(f"{path}: {err}") from None


def load_run(run_dir: str | Path, device: str | torch.device = "cpu") -> RunModels:
    """Rebuild every trained network of a run folder from its config.json and safetensors."""
    from ctp.training.checkpoint import load_weights

    run_dir = Path(run_dir)
    cfg, meta = read_run_config(run_dir)
    obs_dim, act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
    norm_path = run_dir / "normalizers.json"
    if not norm_path.is_file():
        raise CTPError(f"{run_dir} has no normalizers.json: train it first")
    normalizers = Normalizers.from_state_dict(json.loads(norm_path.read_text()))
    builders = {
        "teacher": lambda: build_teacher(cfg, obs_dim),
        "student": lambda: build_student(cfg, obs_dim),
        "inverse_dynamics": lambda: build_inverse_dynamics(cfg, obs_dim, act_dim),
        "critic": lambda: build_critic(cfg, obs_dim),
    }
    loaded = {}
    for name, build in builders.items():
        path = run_dir / f"{name}.safetensors"
        if path.is_file():
            module = build()
            load_weights(path, module)
            loaded[name] = module.to(device).eval().requires_grad_(False)
        else:
            loaded[name] = None
    return RunModels(cfg, obs_dim, act_dim, normalizers, **loaded)
