"""The score of a uniformly random policy, for scale: `python benchmarks/random_policy.py ENV_ID`.

Episode i is reset with seed i and draws actions from U(action space) with its own generator;
prints and (with --out) writes the D4RL normalized score as mean and standard error.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ctp.envs.registry import get_task
from ctp.eval.metrics import mean_stderr, task_score
from ctp.provenance import provenance


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env_id", nargs="?", default="maze2d-umaze-v1")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    task = get_task(args.env_id)
    env = task.make_env()
    low, high = env.action_space.low, env.action_space.high
    scores = []
    for episode in range(args.episodes):
        env.reset(seed=episode)
        rng = np.random.default_rng(episode)
        total = 0.0
        for _ in range(task.max_episode_steps):
            _, reward, terminated, truncated, _ = env.step(rng.uniform(low, high))
            total += float(reward)
            if terminated or truncated:
                break
        scores.append(task.normalized_score(task_score(total, task.score_mode)))
    summary = mean_stderr(scores)
    print(f"{task.name}: random policy, {args.episodes} episodes: {summary}")
    if args.out:
        args.out.write_text(
            json.dumps({"env": task.name, "normalized_score": summary, **provenance()}, indent=2)
        )


if __name__ == "__main__":
    main()
