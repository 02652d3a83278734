"""Teacher training steps/s and one denoiser call with 1 and with 2 torch threads, same process.

    python benchmarks/threads.py [--preset demo] [--steps 100]

Backs the command line's default of one thread on machines with at most 2 cores.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from ctp.conditioning import Condition
from ctp.config import preset
from ctp.diffusion.loss import EDMLoss
from ctp.models import build_teacher
from ctp.provenance import provenance


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    cfg = preset(args.preset, "maze2d-umaze-v1")
    H, B = cfg.data.horizon, cfg.train.teacher.batch_size
    rows = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        teacher = build_teacher(cfg, 4)
        opt = torch.optim.Adam(teacher.parameters(), lr=1e-3)
        loss_fn, x = EDMLoss(), torch.randn(B, H, 4)

        def step(teacher=teacher, opt=opt, loss_fn=loss_fn, x=x) -> None:
            loss = loss_fn(teacher, x, Condition(x[:, 0])).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

        for _ in range(10):
            step()
        start = time.perf_counter()
        for _ in range(args.steps):
            step()
        rate = args.steps / (time.perf_counter() - start)
        plans = torch.randn(500, H, 4)
        sigma = torch.full((500,), cfg.edm.sigma_max)
        with torch.no_grad():
            for _ in range(3):
                teacher(plans, sigma, Condition(plans[:, 0]))
            start = time.perf_counter()
            for _ in range(20):
                teacher(plans, sigma, Condition(plans[:, 0]))
            call_ms = (time.perf_counter() - start) / 20 * 1000
        rows.append(
            {"threads": threads, "teacher_steps_per_s": rate, "denoiser_500_plans_ms": call_ms}
        )
        print(
            f"{threads} thread(s): teacher {rate:6.1f} steps/s (batch {B}), "
            f"one denoiser call on 500 plans {call_ms:6.1f} ms",
            flush=True,
        )
    if args.out:
        args.out.write_text(
            json.dumps({"preset": args.preset, "rows": rows, **provenance()}, indent=2)
        )


if __name__ == "__main__":
    main()
