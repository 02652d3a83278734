"""One planner's repeated decisions with the C library's default handling of freed memory and
with `ctp.memory.keep_freed_memory`, in alternating pairs of fresh processes.

    python benchmarks/malloc.py --run benchmarks/checkpoints/<set> --threads 2 --pairs 8

The allocator setting holds for a whole process, so the two settings cannot share one; each
pair runs one process of each, their order swapped from pair to pair, so that the host's drift
reaches both alike. Each process warms up, then times `--decisions` decisions of one planner
(`--envs` environments x 50 candidates, CTP 1 step by default), the pattern of an evaluation.
Prints and writes (benchmarks/results/malloc-<tag>.json) every process's median, the ratio default /
kept of each pair, and how many pairs the kept setting won.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def child(args) -> None:
    """One process: set the allocator (or not), time the decisions, print one JSON line."""
    import torch

    from ctp.memory import keep_freed_memory
    from ctp.planning.planner import Planner

    if args.keep and not keep_freed_memory():
        raise SystemExit("this C library has no mallopt (glibc only)")
    torch.set_num_threads(args.threads)
    planner = Planner.from_run(
        args.run, device="cpu", sampler=args.sampler, steps=args.steps, candidates=50
    )
    obs = np.zeros((args.envs, planner.models.obs_dim), np.float32)  # (E, obs_dim)
    for _ in range(args.warmup):
        planner.plan(obs)
    seconds = []
    for _ in range(args.decisions):
        start = time.perf_counter()
        planner.plan(obs)
        seconds.append(time.perf_counter() - start)
    print(json.dumps({"median_ms": 1000 * float(np.median(seconds))}))


def _one(args, keep: bool) -> float:
    argv = [sys.executable, __file__, "--child", "--run", str(args.run)]
    argv += ["--threads", str(args.threads), "--sampler", args.sampler, "--steps", str(args.steps)]
    argv += ["--decisions", str(args.decisions), "--warmup", str(args.warmup)]
    argv += ["--envs", str(args.envs)]
    out = subprocess.run(argv + (["--keep"] if keep else []), capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"the timing process failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])["median_ms"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a trained run folder")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of each process")
    parser.add_argument("--sampler", default="ctm", choices=["ctm", "diffusion"])
    parser.add_argument("--steps", type=int, default=1)
    parser.add_argument("--envs", type=int, default=1, help="observations planned per decision")
    parser.add_argument("--pairs", type=int, default=8)
    parser.add_argument("--decisions", type=int, default=60)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--tag", default="", help="results/malloc-<tag>.json (default: none)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--keep", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    if not (args.run / "config.json").is_file():
        raise SystemExit(f"--run {args.run}: not a trained run folder (no config.json)")
    if args.pairs < 1 or args.decisions < 1 or args.envs < 1 or args.warmup < 0:
        raise SystemExit("--pairs, --decisions and --envs must be at least 1, --warmup at least 0")
    import torch

    from ctp.provenance import git_commit, provenance

    git_commit()  # pin the commit this process's code comes from
    torch.set_num_threads(args.threads)  # so that the provenance names the children's threads
    pairs = []
    for i in range(args.pairs):
        order = (False, True) if i % 2 == 0 else (True, False)
        ms = {keep: _one(args, keep) for keep in order}
        pairs.append({"default_ms": ms[False], "kept_ms": ms[True], "kept_first": order[0]})
        print(f"pair {i}: default {ms[False]:.1f} ms, kept {ms[True]:.1f} ms", flush=True)
    ratios = [p["default_ms"] / p["kept_ms"] for p in pairs]
    summary = {
        "run": str(args.run),
        "sampler": args.sampler,
        "steps": args.steps,
        "candidates": 50,
        "envs": args.envs,
        "threads": args.threads,
        "decisions": args.decisions,
        "pairs": pairs,
        "ratio_default_over_kept_median": float(np.median(ratios)),
        "kept_faster_pairs": sum(r > 1 for r in ratios),
    } | provenance("cpu")
    print(
        f"default / kept: median ratio {summary['ratio_default_over_kept_median']:.2f}x, "
        f"kept faster in {summary['kept_faster_pairs']} of {len(pairs)} pairs"
    )
    if args.tag:
        out = RESULTS / f"malloc-{args.tag}.json"
        out.write_text(json.dumps(summary, indent=2) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
