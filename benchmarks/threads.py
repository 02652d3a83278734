"""Teacher training steps/s and one denoiser call with 1 and with 2 torch threads, same process.

    python benchmarks/threads.py [--preset demo] [--steps 100] [--rounds 4] [--out FILE]

Backs the command line's thread default for training on machines with at most 2 cores. The
two thread counts take turns in interleaved rounds (1, 2 in even rounds, 2, 1 in odd ones), so
the host's drift reaches both alike; each row gives the medians over the rounds, the rounds'
own numbers beside them. What else runs on the machine decides the answer (a busy other core
starves the second thread), so each committed file says whether the machine was idle.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from ctp.conditioning import Condition
from ctp.config import preset
from ctp.diffusion.loss import EDMLoss
from ctp.models import build_teacher
from ctp.provenance import cpu_model, provenance

THREADS = (1, 2)


class Trial:
    """One thread count's teacher, optimizer and fixed batch, timed again every round."""

    def __init__(self, cfg, threads: int):
        self.threads = threads
        torch.manual_seed(0)
        self.teacher = build_teacher(cfg, 4)
        self.opt = torch.optim.Adam(self.teacher.parameters(), lr=1e-3)
        H, B = cfg.data.horizon, cfg.train.teacher.batch_size
        self.loss_fn, self.x = EDMLoss(), torch.randn(B, H, 4)  # (B, H, obs_dim)
        self.plans = torch.randn(500, H, 4)  # (500, H, obs_dim)
        self.sigma = torch.full((500,), cfg.edm.sigma_max)

    def step(self) -> None:
        loss = self.loss_fn(self.teacher, self.x, Condition(self.x[:, 0])).mean()
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()

    def call(self) -> None:
        with torch.no_grad():
            self.teacher(self.plans, self.sigma, Condition(self.plans[:, 0]))

    def time(self, steps: int, warmup: int) -> tuple[float, float]:
        """-> (teacher steps/s, ms per denoiser call on 500 plans) on this trial's threads."""
        torch.set_num_threads(self.threads)
        for _ in range(warmup):
            self.step()
        start = time.perf_counter()
        for _ in range(steps):
            self.step()
        rate = steps / (time.perf_counter() - start)
        for _ in range(3):
            self.call()
        start = time.perf_counter()
        for _ in range(20):
            self.call()
        return rate, (time.perf_counter() - start) / 20 * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--steps", type=int, default=100, help="timed training steps a round")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if args.steps < 1 or args.rounds < 1:
        raise SystemExit("--steps and --rounds must be at least 1")
    cfg = preset(args.preset, "maze2d-umaze-v1")
    trials = {t: Trial(cfg, t) for t in THREADS}
    rounds: dict[int, list[tuple[float, float]]] = {t: [] for t in THREADS}
    for i in range(args.rounds):
        for t in THREADS if i % 2 == 0 else THREADS[::-1]:
            rounds[t].append(trials[t].time(args.steps, warmup=10 if i == 0 else 2))
    rows = []
    for t in THREADS:
        rate = statistics.median(r for r, _ in rounds[t])
        call_ms = statistics.median(ms for _, ms in rounds[t])
        rows.append(
            {
                "threads": t,
                "teacher_steps_per_s": rate,
                "denoiser_500_plans_ms": call_ms,
                "rounds": [
                    {"teacher_steps_per_s": r, "denoiser_500_plans_ms": ms} for r, ms in rounds[t]
                ],
            }
        )
        print(
            f"{t} thread(s): teacher {rate:6.1f} steps/s (batch {cfg.train.teacher.batch_size}), "
            f"one denoiser call on 500 plans {call_ms:6.1f} ms (medians of {args.rounds} rounds)",
            flush=True,
        )
    if args.out:
        record = {"preset": args.preset, "steps": args.steps, "rounds": args.rounds, "rows": rows}
        record |= provenance() | {"device": f"{cpu_model()} (1 and 2 threads)"}
        args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
