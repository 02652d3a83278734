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
