"""`train()`: the paper's order of stages (teacher, student, inverse dynamics, critic) over a run folder."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ctp.config import RunConfig
from ctp.data.episodes import join_timeout_episodes
from ctp.data.loading import check_obs_dim, load_dataset
from ctp.data.normalize import GaussianNormalizer, MinMaxNormalizer
from ctp.data.windows import JumpWindows
from ctp.envs.registry import get_task
from ctp.errors import CTPError
from ctp.models import STAGES, Normalizers, build_teacher, resolve_device
from ctp.provenance import provenance
from ctp.training.batches import WindowSampler
from ctp.training.checkpoint import load_weights, write_json
from ctp.training.loop import run_stage
from ctp.training.stages import CriticStage, InverseDynamicsStage, StudentStage, TeacherStage


def fit_normalizers(cfg: RunConfig, windows: JumpWindows) -> Normalizers:
    state_cls = MinMaxNormalizer if cfg.data.normalizer == "minmax" else GaussianNormalizer
    returns = windows.returns
    return Normalizers(
        states=state_cls.fit(windows.observations),
        actions=MinMaxNormalizer.fit(windows.actions),
        return_min=float(np.min(returns)),
        return_max=float(np.max(returns)),
    )


def _prepare_run_dir(cfg: RunConfig, run_dir: Path, dataset_path: Path, obs_dim: int, act_dim: int):
    config_path = run_dir / "config.json"
    meta = {
        "config": json.loads(cfg.to_json()),
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "dataset": str(dataset_path),
    }
    if config_path.is_file():
        old = json.loads(config_path.read_text())
        if old.get("config") != meta["config"]:
            raise CTPError(
                f"{run_dir} already holds a run with a different configuration; "
                "pass a new --out folder (or the same options to resume)"
            )
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json(config_path, meta | {"created": provenance()})


def train(
    cfg: RunConfig,
    dataset_path: str | Path,
    run_dir: str | Path,
    *,
    stages: Sequence[str] = STAGES,
    progress: bool = True,
    stop_after: int | None = None,
) -> Path:
    """Train the requested stages into `run_dir`; re-running the same call resumes.

    Returns the run folder. Stages already finished (their .safetensors present) are skipped.
    """
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise CTPError(f"unknown stage {unknown[0]!r}; stages are {', '.join(STAGES)}")
    run_dir, dataset_path = Path(run_dir), Path(dataset_path)
    task = get_task(cfg.env_id)
    dataset = load_dataset(dataset_path, max_episode_steps=task.max_episode_steps)
    check_obs_dim(dataset, task.obs_dim, task.name)
    if cfg.data.join_timeouts:
        dataset = join_timeout_episodes(dataset)
    windows = JumpWindows(dataset, cfg.data.horizon, cfg.data.stride, cfg.data.gamma)
    obs_dim, act_dim = dataset.obs_dim, dataset.act_dim
    _prepare_run_dir(cfg, run_dir, dataset_path, obs_dim, act_dim)

    norm_path = run_dir / "normalizers.json"
    if norm_path.is_file():
        normalizers = Normalizers.from_state_dict(json.loads(norm_path.read_text()))
    else:
        normalizers = fit_normalizers(cfg, windows)
        write_json(norm_path, normalizers.state_dict())

    import torch

    torch.manual_seed(cfg.train.seed)
    device = resolve_device(cfg.train.device)
    sampler = WindowSampler(windows, normalizers, device, cfg.train.seed)
    for index, name in enumerate(STAGES):
        if name not in stages or (run_dir / f"{name}.safetensors").is_file():
            continue
        torch.manual_seed(cfg.train.seed + 100 * index)
        sampler.rng = np.random.default_rng([cfg.train.seed, index])
        if name == "teacher":
            stage = TeacherStage(cfg, sampler, device, obs_dim)
        elif name == "student":
            teacher_path = run_dir / "teacher.safetensors"
            if not teacher_path.is_file():
                raise CTPError(f"{run_dir} has no trained teacher: train the teacher stage first")
            teacher = build_teacher(cfg, obs_dim)
            load_weights(teacher_path, teacher)
            stage = StudentStage(cfg, sampler, device, obs_dim, teacher)
        elif name == "inverse_dynamics":
            stage = InverseDynamicsStage(cfg, sampler, device, obs_dim, act_dim)
        else:
            stage = CriticStage(cfg, sampler, device, obs_dim)
        budget = stage.stage_cfg.steps
        run_stage(
            stage,
            run_dir,
            total_steps=budget,
            checkpoint_every=cfg.train.checkpoint_every,
            log_every=cfg.train.log_every,
            progress=progress,
            stop_after=stop_after,
        )
        if not (run_dir / f"{name}.safetensors").is_file():
            break
    return run_dir
