"""Whole `ctp evaluate` runs with 1 and with 2 torch threads, in alternating pairs of fresh processes.

    python benchmarks/eval_threads.py --run benchmarks/checkpoints/<set> --episodes 10 --pairs 4

Asks whether one evaluation process on a 2-core machine should plan on both cores. Each pair
runs the same evaluation (same episodes, seeds, sampler) once with `CTP_THREADS=1` and once
with `CTP_THREADS=2`, their order swapped from pair to pair so that the host's drift reaches
both alike, and reads each run's wall seconds and decision latency from its results JSON.
Prints and writes (benchmarks/results/eval-threads-<tag>.json) every run, the ratio
1 thread / 2 threads of each pair, how many pairs two threads won, and whether the two
settings scored the same episodes alike (float sums in another order may steer an episode
elsewhere).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
THREADS = (1, 2)


def _evaluate(args, threads: int, out: Path) -> dict:
    """One `ctp evaluate` process on `threads` torch threads -> its results JSON."""
    argv = [sys.executable, "-m", "ctp", "evaluate", str(args.run)]
    argv += ["--episodes", str(args.episodes), "--seed", "0", "--device", "cpu"]
    argv += ["--sampler", args.sampler, "--steps", str(args.steps), "--envs", str(args.envs)]
    argv += ["--out", str(out), "--no-plot", "--no-progress"]
    env = os.environ | {"CTP_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
    done = subprocess.run(argv, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        raise SystemExit(f"the evaluation on {threads} thread(s) failed: {last}")
    return json.loads(out.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a trained run folder")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--sampler", default="ctm", choices=["ctm", "diffusion"])
    parser.add_argument("--steps", type=int, default=1)
    parser.add_argument("--envs", type=int, default=10, help="environments in lock-step")
    parser.add_argument("--pairs", type=int, default=4)
    parser.add_argument("--tag", default="", help="results/eval-threads-<tag>.json (default: none)")
    args = parser.parse_args()
    if not (args.run / "config.json").is_file():
        raise SystemExit(f"--run {args.run}: not a trained run folder (no config.json)")
    if min(args.pairs, args.episodes, args.envs, args.steps) < 1:
        raise SystemExit("--pairs, --episodes, --envs and --steps must be at least 1")
    from ctp.provenance import cpu_model, git_commit, provenance

    git_commit()  # pin the commit this process's code comes from
    pairs, malloc = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            order = THREADS if i % 2 == 0 else THREADS[::-1]
            runs = {t: _evaluate(args, t, Path(tmp) / f"pair{i}-{t}.json") for t in order}
            one, two = runs[1], runs[2]
            malloc = {"malloc": one["malloc"]} if "malloc" in one else {}  # the children's
            pairs.append(
                {
                    "first_threads": order[0],
                    "wall_s": {str(t): runs[t]["wall_seconds"] for t in THREADS},
                    "latency_ms": {str(t): runs[t]["latency_ms"] for t in THREADS},
                    "normalized_score": {str(t): runs[t]["normalized_score"] for t in THREADS},
                    "same_episode_scores": one["episode_scores"] == two["episode_scores"],
                }
            )
            print(
                f"pair {i}: 1 thread {one['wall_seconds']:.1f} s, "
                f"2 threads {two['wall_seconds']:.1f} s",
                flush=True,
            )
    ratios = [p["wall_s"]["1"] / p["wall_s"]["2"] for p in pairs]
    summary = {
        "run": str(args.run),
        "sampler": args.sampler,
        "steps": args.steps,
        "episodes": args.episodes,
        "envs": args.envs,
        "pairs": pairs,
        "ratio_one_over_two_threads_median": float(np.median(ratios)),
        "two_threads_faster_pairs": sum(r > 1 for r in ratios),
        "same_episode_scores_pairs": sum(p["same_episode_scores"] for p in pairs),
    } | provenance("cpu")
    summary |= {"device": f"{cpu_model()} (1 and 2 threads)"} | malloc
    print(
        f"1 thread / 2 threads, wall time: median ratio "
        f"{summary['ratio_one_over_two_threads_median']:.2f}x, two threads faster in "
        f"{summary['two_threads_faster_pairs']} of {len(pairs)} pairs; the same episode scores "
        f"in {summary['same_episode_scores_pairs']} of {len(pairs)}"
    )
    if args.tag:
        out = RESULTS / f"eval-threads-{args.tag}.json"
        out.write_text(json.dumps(summary, indent=2) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
