"""Maze2D generator speed on one core: steps/s per maze against the 25 000 steps/s target.

    python benchmarks/datagen_speed.py [--steps 200000] [--noisy]

Runs `ctp.datagen.generate_maze2d` with OMP_NUM_THREADS=1, pinned to one CPU where the OS allows,
writing into a temporary directory. Exits 1 if any maze is below the target.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

TARGET_STEPS_PER_S = 25_000
TASKS = ("maze2d-umaze-v1", "maze2d-medium-v1", "maze2d-large-v1")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="steps per maze")
    parser.add_argument("--noisy", action="store_true", help="add D4RL's N(0, 0.5^2) noise")
    args = parser.parse_args()

    os.environ["OMP_NUM_THREADS"] = "1"
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    from ctp.datagen.maze2d import generate_maze2d

    ok = True
    print(f"{'task':<18} {'steps':>8} {'loop s':>7} {'total s':>8} {'steps/s':>9}  target")
    with tempfile.TemporaryDirectory() as tmp:
        for task in TASKS:
            summary = generate_maze2d(
                task, Path(tmp) / f"{task}.hdf5", steps=args.steps, noisy=args.noisy, progress=False
            )
            rate = float(summary["steps_per_s"])
            passed = rate >= TARGET_STEPS_PER_S
            ok &= passed
            print(
                f"{task:<18} {summary['steps']:>8} {summary['loop_seconds']:>7.2f} "
                f"{summary['seconds']:>8.2f} {rate:>9.0f}  {TARGET_STEPS_PER_S} "
                f"{'PASS' if passed else 'FAIL'}"
            )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
