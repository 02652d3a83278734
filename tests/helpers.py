"""Small helpers shared by several test files (tests/conftest.py puts this folder on sys.path)."""

import dataclasses
import os
import socket

from ctp.config import RunConfig, StageConfig, preset


def tiny_config(steps: int, *, checkpoint_every: int = 3) -> RunConfig:
    """The tiny maze2d-umaze preset on the CPU with every stage at `steps` steps, batch 8."""
    cfg = preset("tiny", "maze2d-umaze-v1")
    stage = StageConfig(steps=steps, lr=1e-3, batch_size=8)
    return dataclasses.replace(
        cfg,
        train=dataclasses.replace(
            cfg.train,
            teacher=stage,
            student=stage,
            inverse_dynamics=stage,
            critic=stage,
            checkpoint_every=checkpoint_every,
            device="cpu",
        ),
    )


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def join_env(rank: int, world: int, port: int) -> None:
    """The environment variables torchrun would set for `rank` of `world` on this machine."""
    os.environ.update(
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        WORLD_SIZE=str(world),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )


def tiny_models(*, random_weights: bool = False):
    """Untrained RunModels of the `tiny` preset for maze2d-umaze (obs_dim 4, act_dim 2, H = 8).

    random_weights: draw every weight from N(0, 0.2^2), the zero-initialised output layers too,
    so that every part of a plan depends on the network (for comparing code paths).
    """
    import numpy as np
    import torch

    from ctp.data.normalize import MinMaxNormalizer
    from ctp.models import (
        Normalizers,
        RunModels,
        build_critic,
        build_inverse_dynamics,
        build_student,
        build_teacher,
    )

    torch.manual_seed(0)
    cfg = preset("tiny", "maze2d-umaze-v1")
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, horizon=8))
    teacher = build_teacher(cfg, 4)
    parts = [teacher, build_student(cfg, 4, teacher), build_inverse_dynamics(cfg, 4, 2)]
    parts.append(build_critic(cfg, 4))
    if random_weights:
        with torch.no_grad():
            for module in parts:
                for p in module.parameters():
                    p.copy_(0.2 * torch.randn_like(p))
    states = MinMaxNormalizer(np.array([0.3, 0.3, -5.0, -5.0]), np.array([3.3, 3.3, 5.0, 5.0]))
    actions = MinMaxNormalizer(-np.ones(2), np.ones(2))
    return RunModels(cfg, 4, 2, Normalizers(states, actions, 0.0, 1.0), *(m.eval() for m in parts))


def short_umaze(steps: int):
    """maze2d-umaze-v1's TaskInfo with episodes cut to `steps` steps."""
    from ctp.envs.registry import get_task

    return dataclasses.replace(get_task("maze2d-umaze-v1"), max_episode_steps=steps)


def install_short_umaze(steps: int) -> None:
    """Make ctp.eval.rollout see maze2d-umaze-v1 with `steps`-step episodes (this process only:
    for spawned workers; in-process tests use the `install_task` fixture)."""
    import ctp.eval.rollout as rollout

    task, real = short_umaze(steps), rollout.get_task
    rollout.get_task = lambda env_id: task if env_id == task.name else real(env_id)
