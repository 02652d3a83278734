"""`train()`: the paper's order of stages (teacher, student, inverse dynamics, critic) over a run folder.

Launched by `torchrun --nproc_per_node=K`, every rank runs `train()` on the same arguments: it
joins the process group (ctp.distributed), reads the same data, draws its own windows and noise,
and only rank 0 writes to the run folder (docs/scale-out.md).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ctp import distributed
from ctp.config import DataConfig, RunConfig, check_maze2d_switches
from ctp.data.episodes import OfflineDataset, goal_arrival_paths, join_timeout_episodes
from ctp.data.loading import check_dims, load_dataset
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


def _prepare_run_dir(
    cfg: RunConfig,
    run_dir: Path,
    dataset_path: Path,
    windows: JumpWindows,
    obs_dim: int,
    act_dim: int,
    dataset_note: str | None,
) -> Normalizers:
    """Check or write config.json, and read or fit (and write) normalizers.json.

    Every rank looks before rank 0 writes, so all ranks agree on what was there.
    """
    config_path, norm_path = run_dir / "config.json", run_dir / "normalizers.json"
    meta = {
        "config": json.loads(cfg.to_json()),
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "dataset": str(dataset_path),
        "dataset_note": dataset_note,
    }
    has_config = config_path.is_file()
    if has_config:
        old = json.loads(config_path.read_text()).get("config")
        # Rebuilt, so a folder written before a field existed compares with that field's default.
        old = None if old is None else RunConfig.from_json(json.dumps(old))
        if old is None or not old.trains_as(cfg):
            raise CTPError(
                f"{run_dir} already holds a run with a different configuration; "
                "pass a new --out folder (or the same options to resume)"
            )
    fitted = not norm_path.is_file()
    if fitted:
        normalizers = fit_normalizers(cfg, windows)  # the same statistics on every rank
    else:
        normalizers = Normalizers.from_state_dict(json.loads(norm_path.read_text()))
    distributed.barrier()
    if distributed.is_main():
        run_dir.mkdir(parents=True, exist_ok=True)
        if not has_config:
            write_json(config_path, meta | {"created": provenance()})
        if fitted:
            write_json(norm_path, normalizers.state_dict())
    distributed.barrier()
    return normalizers


def _build_stage(
    name: str,
    cfg: RunConfig,
    sampler: WindowSampler,
    device: torch.device,
    run_dir: Path,
    obs_dim: int,
    act_dim: int,
):
    if name == "teacher":
        return TeacherStage(cfg, sampler, device, obs_dim)
    if name == "student":
        teacher_path = run_dir / "teacher.safetensors"
        if not teacher_path.is_file():
            raise CTPError(f"{run_dir} has no trained teacher: train the teacher stage first")
        teacher = build_teacher(cfg, obs_dim)
        load_weights(teacher_path, teacher)
        return StudentStage(cfg, sampler, device, obs_dim, teacher)
    if name == "inverse_dynamics":
        return InverseDynamicsStage(cfg, sampler, device, obs_dim, act_dim)
    return CriticStage(cfg, sampler, device, obs_dim)


def training_windows(d: DataConfig, dataset: OfflineDataset) -> tuple[JumpWindows, JumpWindows]:
    """(windows of the teacher, student and critic, windows of the inverse dynamics).

    Maze2D episodes are first joined into one trajectory (`join_timeouts`) and optionally cut
    into goal-arrival paths (`paths`); the inverse dynamics, which reads only a_k and s_{k+M},
    may keep the uncut episodes (`inverse_dynamics_data`).
    """
    if d.join_timeouts:
        dataset = join_timeout_episodes(dataset)
    episodes = dataset
    if d.paths == "goal_arrivals":
        dataset = goal_arrival_paths(dataset, d.max_path_length)
    windows = JumpWindows(dataset, d.horizon, d.stride, d.gamma, d.reward_offset, d.absorbing_end)
    if d.inverse_dynamics_data == "episodes" and episodes is not dataset:
        return windows, JumpWindows(episodes, d.horizon, d.stride, d.gamma, d.reward_offset)
    return windows, windows


def _check_inverse_dynamics(cfg: RunConfig, obs_dim: int) -> None:
    """Refuse the inverse dynamics' switches before any stage trains, not when its stage starts."""
    h, noise = cfg.heads, cfg.train.inverse_dynamics_noise
    relative, target = h.inverse_dynamics_relative, h.inverse_dynamics_target_dims
    if not 0 <= relative <= (target or obs_dim) <= obs_dim or target < 0:
        raise CTPError(
            "heads.inverse_dynamics_relative and inverse_dynamics_target_dims need "
            f"0 <= relative <= target dims <= {obs_dim} (the state's dimensions; target dims "
            f"0 means all), got {relative} and {target}"
        )
    if noise < 0:
        raise CTPError(f"train.inverse_dynamics_noise must be 0 or more, got {noise}")


def train(
    cfg: RunConfig,
    dataset_path: str | Path,
    run_dir: str | Path,
    *,
    stages: Sequence[str] = STAGES,
    progress: bool = True,
    stop_after: int | None = None,
    time_limit_s: float | None = None,
) -> Path:
    """Train the requested stages into `run_dir`; re-running the same call resumes.

    Returns the run folder. Stages already finished (their .safetensors present) are skipped.
    `stop_after` (steps) and `time_limit_s` (wall-clock seconds) end each stage's call early
    with a checkpoint; the call then returns without training later stages. Under torchrun
    (WORLD_SIZE > 1) the ranks train one model data-parallel; each stage's batch_size is the
    global batch and must be divisible by the number of processes.
    """
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise CTPError(f"unknown stage {unknown[0]!r}; stages are {', '.join(STAGES)}")
    run_dir, dataset_path = Path(run_dir), Path(dataset_path)
    task = get_task(cfg.env_id)
    dataset = load_dataset(dataset_path, max_episode_steps=task.max_episode_steps)
    if task.adapt_dataset is not None:
        dataset = task.adapt_dataset(dataset)
    check_dims(dataset, task.name, obs_dim=task.obs_dim, act_dim=task.act_dim)
    check_maze2d_switches(cfg)
    windows, id_windows = training_windows(cfg.data, dataset)
    obs_dim, act_dim = dataset.obs_dim, dataset.act_dim
    _check_inverse_dynamics(cfg, obs_dim)

    device, created = distributed.setup(resolve_device(cfg.train.device))
    try:
        normalizers = _prepare_run_dir(
            cfg, run_dir, dataset_path, windows, obs_dim, act_dim, dataset.metadata.get("note")
        )
        torch.manual_seed(cfg.train.seed)
        rank = distributed.rank()
        sampler = WindowSampler(windows, normalizers, device, cfg.train.seed)
        id_sampler = sampler
        if id_windows is not windows:
            id_sampler = WindowSampler(id_windows, normalizers, device, cfg.train.seed)
        for index, name in enumerate(STAGES):
            if name not in stages or (run_dir / f"{name}.safetensors").is_file():
                continue
            # The same initial weights on every rank; its own stream of windows per rank.
            seed = cfg.train.seed_of(name)
            torch.manual_seed(seed + 100 * index)
            stage_sampler = id_sampler if name == "inverse_dynamics" else sampler
            stage_sampler.rng = np.random.default_rng([seed, index] + ([rank] if rank else []))
            stage = _build_stage(name, cfg, stage_sampler, device, run_dir, obs_dim, act_dim)
            run_stage(
                stage,
                run_dir,
                total_steps=stage.stage_cfg.steps,
                checkpoint_every=cfg.train.checkpoint_every,
                log_every=cfg.train.log_every,
                progress=progress,
                stop_after=stop_after,
                time_limit_s=time_limit_s,
            )
            del stage  # its DataParallel modules hold the process group
            if not (run_dir / f"{name}.safetensors").is_file():
                break
    finally:
        if created:
            distributed.shutdown()
    return run_dir
