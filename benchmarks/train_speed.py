"""Training throughput per stage, and the overhead of data loading and bookkeeping.

For each stage this times `stage.step()` (sampling a batch, loss, backward, optimizer, EMA,
metrics) and a pure forward + backward + optimizer step of the same losses on one preloaded
batch, and prints steps/s and their ratio. Target (issue: models and training): the overhead is
at most 15 %.

    python benchmarks/train_speed.py --preset cpu --dataset data/maze2d-umaze-v1.hdf5
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from ctp.conditioning import Condition
from ctp.config import preset
from ctp.data.episodes import join_timeout_episodes
from ctp.data.loading import load_dataset
from ctp.data.windows import JumpWindows
from ctp.models import build_teacher, resolve_device
from ctp.planning.critic import critic_loss
from ctp.planning.inverse_dynamics import inverse_dynamics_loss
from ctp.provenance import provenance
from ctp.training.batches import WindowSampler
from ctp.training.stages import (
    CriticStage,
    InverseDynamicsStage,
    StudentStage,
    TeacherStage,
)
from ctp.training.train import fit_normalizers


def _rate(fn, steps: int, warmup: int, device) -> float:
    for _ in range(warmup):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return steps / (time.perf_counter() - start)


def _pure_step(stage, batch) -> None:
    """Loss forward, backward, gradient clipping and optimizer step on a preloaded batch: the
    update the configuration asks for, without data sampling, EMA updates or metrics."""
    cond = Condition(batch.states[:, 0])
    if isinstance(stage, TeacherStage):
        loss = stage.loss(stage.model, batch.states, cond, generator=stage.generator).mean()
    elif isinstance(stage, StudentStage):
        ctm, _ = stage.ctm_loss(
            stage.model, stage.target, stage.teacher, batch.states, cond, generator=stage.generator
        )
        dsm = stage.dsm_loss(stage.model, batch.states, cond, generator=stage.generator)
        loss = ctm.mean() + stage.cfg.ctm.lambda_dsm * dsm.mean()
    elif isinstance(stage, InverseDynamicsStage):
        loss = inverse_dynamics_loss(
            stage.model, batch.states[:, 0], batch.next_states, batch.actions
        ).mean()
    else:
        loss = critic_loss(stage.model, batch.states, batch.returns).mean()
    stage.opt.zero_grad(set_to_none=True)
    loss.backward()
    clip = stage.cfg.train.grad_clip
    if clip > 0:
        torch.nn.utils.clip_grad_norm_(stage.model.parameters(), clip)
    stage.opt.step()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="maze2d-umaze-v1")
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args()

    cfg = preset(args.preset, args.env)
    device = resolve_device(args.device)
    ds = load_dataset(args.dataset)
    if cfg.data.join_timeouts:
        ds = join_timeout_episodes(ds)
    windows = JumpWindows(ds, cfg.data.horizon, cfg.data.stride, cfg.data.gamma)
    norms = fit_normalizers(cfg, windows)
    sampler = WindowSampler(windows, norms, device, 0)
    teacher = build_teacher(cfg, ds.obs_dim)
    stages = {
        "teacher": TeacherStage(cfg, sampler, device, ds.obs_dim),
        "student": StudentStage(cfg, sampler, device, ds.obs_dim, teacher),
        "inverse_dynamics": InverseDynamicsStage(cfg, sampler, device, ds.obs_dim, ds.act_dim),
        "critic": CriticStage(cfg, sampler, device, ds.obs_dim),
    }
    rows = []
    for name, stage in stages.items():
        batch_size = stage.stage_cfg.batch_size
        fixed = sampler.sample(batch_size)
        pure_rate = _rate(lambda s=stage, b=fixed: _pure_step(s, b), args.steps, 3, device)
        full_rate = _rate(lambda s=stage: s.step(0), args.steps, 3, device)
        overhead = pure_rate / full_rate - 1
        rows.append(
            {
                "stage": name,
                "batch_size": batch_size,
                "steps_per_s": full_rate,
                "pure_steps_per_s": pure_rate,
                "overhead": overhead,
                "target_overhead": 0.15,
                "pass": overhead <= 0.15,
            }
        )
        print(
            f"{name:17s} batch {batch_size:4d}  {full_rate:8.2f} steps/s  "
            f"pure fwd+bwd {pure_rate:8.2f} steps/s  overhead {100 * overhead:+6.1f} %  "
            f"({'PASS' if overhead <= 0.15 else 'FAIL'} at 15 %)"
        )
    report = {"preset": args.preset, "env": args.env, "stages": rows, **provenance(device)}
    if args.out:
        args.out.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
