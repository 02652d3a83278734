"""Data-parallel training on 2 gloo processes equals one process on the global batch, keeps every
rank's weights and EMA copies identical, resumes per-rank RNG streams, and runs under torchrun."""

from __future__ import annotations

import dataclasses
import functools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from safetensors.torch import load_file
from torch import nn

from ctp import distributed
from ctp.config import RunConfig, preset
from ctp.consistency.loss import adaptive_weight
from ctp.errors import CTPError
from ctp.models import STAGES, build_teacher, load_run
from ctp.training.batches import Batch
from ctp.training.ema import ema_decay, ema_update
from ctp.training.stages import (
    CriticStage,
    StudentStage,
    TeacherStage,
    _condition,
    synced_adaptive_weight,
)
from ctp.training.train import train
from helpers import free_port, join_env, tiny_config

WORLD = 2
OBS_DIM, ACT_DIM = 4, 2


def _global_batch(cfg: RunConfig) -> Batch:
    """One fixed batch of 8 windows, the same on every rank."""
    g = torch.Generator().manual_seed(123)
    B, H = cfg.train.critic.batch_size, cfg.data.horizon
    states = torch.rand((B, H, OBS_DIM), generator=g) * 2 - 1  # (B, H, D)
    actions = torch.rand((B, ACT_DIM), generator=g) * 2 - 1
    return Batch(states, actions, states[:, 1], torch.rand(B, generator=g) * 2 - 1)


class _ShareSampler:
    """Rank r's share: rows [r n, (r + 1) n) of one fixed global batch, for draws of n."""

    def __init__(self, batch: Batch, rank: int):
        self.batch, self.rank = batch, rank
        self.rng = np.random.default_rng(0)

    def sample(self, n: int) -> Batch:
        rows = slice(self.rank * n, (self.rank + 1) * n)
        b = self.batch
        return Batch(b.states[rows], b.actions[rows], b.next_states[rows], b.returns[rows])


class _RandomSampler:
    """Fresh random windows from a per-rank stream."""

    def __init__(self, cfg: RunConfig, rank: int):
        self.horizon = cfg.data.horizon
        self.rng = np.random.default_rng([7, rank])

    def sample(self, n: int) -> Batch:
        states = torch.from_numpy(self.rng.uniform(-1, 1, (n, self.horizon, OBS_DIM))).float()
        actions = torch.from_numpy(self.rng.uniform(-1, 1, (n, ACT_DIM))).float()
        return Batch(states, actions, states[:, 1], torch.zeros(n))


def _flat(module: nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in module.parameters()])


def _same_on_every_rank(x: torch.Tensor) -> bool:
    copies = [torch.empty_like(x) for _ in range(WORLD)]
    dist.all_gather(copies, x)
    return all(torch.equal(copies[0], c) for c in copies[1:])


def _worker(rank: int, port: int, out: str, dataset: str) -> None:
    join_env(rank, WORLD, port)
    torch.set_num_threads(1)
    device, created = distributed.setup(torch.device("cpu"))
    assert created and distributed.world_size() == WORLD and distributed.rank() == rank
    out_dir, cfg, cpu = Path(out), tiny_config(8), torch.device("cpu")
    batch = _global_batch(cfg)

    # One synchronised step of a deterministic loss and of the teacher's noisy loss.
    torch.manual_seed(0)
    critic = CriticStage(cfg, _ShareSampler(batch, rank), cpu, OBS_DIM)
    critic.step(0)
    torch.manual_seed(0)
    teacher = TeacherStage(cfg, _ShareSampler(batch, rank), cpu, OBS_DIM)
    generator_state = teacher.generator.get_state()
    teacher.step(0)
    torch.save(
        {
            "critic": critic.model.state_dict(),
            "teacher": teacher.model.state_dict(),
            "teacher_ema": teacher.ema.state_dict(),
            "generator": generator_state,
            "batch_size": critic.batch_size,
        },
        out_dir / f"step-{rank}.pt",
    )

    # The adaptive weight of rank shares equals the one of the whole batch.
    torch.manual_seed(0)
    layer, x = nn.Linear(3, 2), torch.randn(8, 3)

    def losses(rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y = layer(rows)
        return (y**2).mean(), y.sin().mean()

    share = losses(x[4 * rank : 4 * (rank + 1)])
    synced = synced_adaptive_weight(*share, layer.weight, lo=0.0, hi=1e4)
    whole = adaptive_weight(*losses(x), layer.weight, lo=0.0, hi=1e4)
    assert torch.allclose(synced, whole, rtol=1e-6), (synced, whole)

    # Student with CTM + DSM, then GAN steps (generator and discriminator alternate from step 4):
    # online, EMA target and discriminator stay identical across ranks fed different data.
    torch.manual_seed(0)
    student = StudentStage(cfg, _RandomSampler(cfg, rank), cpu, OBS_DIM, build_teacher(cfg, 4))
    before = _flat(student.target).clone()
    for step in range(7):
        student.step(step)
    assert _same_on_every_rank(_flat(student.model))
    assert _same_on_every_rank(_flat(student.target))
    assert _same_on_every_rank(_flat(student.disc))
    assert not torch.equal(_flat(student.target), before)
    assert not _same_on_every_rank(student.sampler.sample(4).states.flatten())

    # The same with the compiled, DDP-wrapped student (aot_eager: no C++ build on CPU).
    torch.compile = functools.partial(torch.compile, backend="aot_eager")  # this process only
    compiled = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, compile=True))
    torch.manual_seed(0)
    student = StudentStage(compiled, _RandomSampler(cfg, rank), cpu, OBS_DIM, build_teacher(cfg, 4))
    assert hasattr(student.train_model, "_orig_mod")
    for step in range(5):
        student.step(step)
    assert _same_on_every_rank(_flat(student.model))
    assert _same_on_every_rank(_flat(student.target))

    # Whole runs: straight, and stopped mid-teacher then resumed.
    train(cfg, dataset, out_dir / "straight", progress=False)
    train(cfg, dataset, out_dir / "resumed", progress=False, stop_after=4)
    assert not (out_dir / "resumed" / "teacher.safetensors").exists()
    train(cfg, dataset, out_dir / "resumed", progress=False)
    dist.destroy_process_group()


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return {
        f"{name}/{k}": v
        for name in STAGES
        for k, v in load_file(str(run / f"{name}.safetensors")).items()
    }


def _assert_close(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=0, msg=k)


def test_two_processes_match_one_process_and_resume(tmp_path, umaze_dataset):
    mp.spawn(_worker, args=(free_port(), str(tmp_path), str(umaze_dataset)), nprocs=WORLD)
    ranks = [torch.load(tmp_path / f"step-{r}.pt", weights_only=False) for r in range(WORLD)]
    assert ranks[0]["batch_size"] == 4
    assert not torch.equal(ranks[0]["generator"], ranks[1]["generator"])
    for key in ("critic", "teacher", "teacher_ema"):
        _assert_close(ranks[0][key], ranks[1][key])

    cfg, batch, cpu = tiny_config(8), _global_batch(tiny_config(8)), torch.device("cpu")
    torch.manual_seed(0)
    critic = CriticStage(cfg, _ShareSampler(batch, 0), cpu, OBS_DIM)
    initial = _flat(critic.model).clone()
    critic.step(0)  # one process, the whole batch of 8
    assert not torch.allclose(_flat(critic.model), initial, atol=1e-4)
    _assert_close(critic.model.state_dict(), ranks[0]["critic"])

    # The teacher reference: the mean of each rank's loss, with that rank's noise generator.
    torch.manual_seed(0)
    teacher = TeacherStage(cfg, _ShareSampler(batch, 0), cpu, OBS_DIM)
    shares = []
    for r in range(WORLD):
        b = _ShareSampler(batch, r).sample(4)
        g = torch.Generator()
        g.set_state(ranks[r]["generator"])
        loss = teacher.loss(teacher.model, b.states, _condition(b, cfg), generator=g)
        shares.append(loss.mean())
    teacher._apply(sum(shares) / WORLD, teacher.model, teacher.opt)
    ema_update(
        teacher.ema, teacher.model, ema_decay(0, cfg.train.teacher_ema, cfg.train.ema_rampup)
    )
    _assert_close(teacher.model.state_dict(), ranks[0]["teacher"])
    _assert_close(teacher.ema.state_dict(), ranks[0]["teacher_ema"])

    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    a, b = _weights(straight), _weights(resumed)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    state = torch.load(straight / "state" / "teacher.pt", weights_only=False)
    rngs = state["stage"]["rank_rngs"]
    assert len(rngs) == WORLD and rngs[0]["data"] != rngs[1]["data"]
    assert load_run(straight).critic is not None

    # A two-process checkpoint cannot be resumed by one process.
    (resumed / "critic.safetensors").unlink()
    with pytest.raises(CTPError, match="written by 2 training process"):
        train(cfg, umaze_dataset, resumed, progress=False)


def _rank_logs(log_dir: Path) -> str:
    """The tail of every rank's stderr that torchrun kept in log_dir (to tell which rank died)."""
    parts = [
        f"--- {path.relative_to(log_dir)}:\n{path.read_text()[-1500:]}"
        for path in sorted(log_dir.rglob("stderr.log"))
    ]
    return "\n".join(parts)


def test_torchrun_trains_every_stage(tmp_path, umaze_dataset):
    run = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1", MASTER_ADDR="127.0.0.1")
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nnodes=1",
        f"--nproc_per_node={WORLD}",
        "--master_addr=127.0.0.1",
        f"--master_port={free_port()}",
        f"--log-dir={tmp_path / 'logs'}",
        "--tee=3",
        "-m",
        "ctp",
        "train",
        "maze2d-umaze-v1",
        "--dataset",
        str(umaze_dataset),
        "--out",
        str(run),
        "--preset",
        "tiny",
        "--device",
        "cpu",
        "--no-progress",
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, _rank_logs(tmp_path / "logs") + proc.stderr[-2000:]
    models = load_run(run)
    assert all(getattr(models, s) is not None for s in STAGES)
    state = torch.load(run / "state" / "student.pt", weights_only=False)
    assert len(state["stage"]["rank_rngs"]) == WORLD
    lines = (run / "metrics.jsonl").read_text().splitlines()
    steps = preset("tiny", "maze2d-umaze-v1").train.teacher.steps
    log_every = preset("tiny", "maze2d-umaze-v1").train.log_every
    assert sum('"teacher"' in x for x in lines) == steps // log_every  # rank 0 alone logs


def test_a_batch_that_does_not_split_is_refused(monkeypatch):
    monkeypatch.setattr(distributed, "world_size", lambda: 3)
    with pytest.raises(CTPError, match=r"train.critic.batch_size=8 is not divisible by the 3"):
        CriticStage(tiny_config(8), None, torch.device("cpu"), OBS_DIM)
