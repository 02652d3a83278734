"""The inverse dynamics alone on driven Maze2D paths (ctp.eval.tracking), no planner.

For each run: `--starts` dataset states (the same for every run of a maze), `--steps`
environment steps with a_j = h(s_now, s_{k+j+M}) where s_{k+j+M} is the dataset's own state M
steps ahead, with and without Gaussian noise on those targets; the distance between the ball
and the dataset's path. The replay of the dataset's actions from the same states (zero error)
is the first row of every maze. One JSON per maze under benchmarks/results/maze2d-tracking/,
the table in benchmarks/results/maze2d-tracking.md.

    python benchmarks/maze2d_tracking.py --maze medium --runs maze2d-medium-v1-goal_inpainting \\
        maze2d-medium-v1-goal_inpainting-teacher30000-id20000-rel2
"""

from __future__ import annotations

import json
from pathlib import Path

from maze2d import CHECKPOINTS, RESULTS, _write, checked_maze_runs, maze_runs_parser, maze_sections

OUT = RESULTS / "maze2d-tracking"
REPORT = RESULTS / "maze2d-tracking.md"
NOISE = {"none": 0.0, "pos 0.1, vel 0.5": [0.1, 0.1, 0.5, 0.5]}  # raw units, per state dim


def measure(env_id: str, runs: list[str], data_dir: Path, starts: int, steps: int) -> dict:
    """Every run's tracking on one maze's dataset, and the dataset replay, as one JSON object."""
    from ctp.data.loading import load_dataset
    from ctp.envs.registry import get_task
    from ctp.eval.tracking import inverse_dynamics_act, track, tracking_starts
    from ctp.models import load_run
    from ctp.provenance import provenance

    task = get_task(env_id)
    dataset = load_dataset(data_dir / f"{env_id}.hdf5", max_episode_steps=task.max_episode_steps)
    observations = [e.observations for e in dataset.episodes]
    actions = [e.actions for e in dataset.episodes]
    models = {name: load_run(CHECKPOINTS / name) for name in runs}
    strides = {m.config.data.stride for m in models.values()} or {task.stride}
    if len(strides) != 1:
        raise SystemExit(f"the runs plan with different strides {sorted(strides)}: track apart")
    stride = strides.pop()
    picked = tracking_starts([len(o) for o in observations], steps, stride, starts, seed=0)

    def run(act=None, noise=0.0) -> dict:
        return track(
            task.make_env,
            observations,
            actions,
            picked,
            steps=steps,
            stride=stride,
            act=act,
            target_noise=noise,
        )

    rows = {"dataset actions (replay)": {"none": run()}}
    for name, m in models.items():
        act = inverse_dynamics_act(m)
        rows[name] = {label: run(act, noise) for label, noise in NOISE.items()}
        print(f"{name}: {rows[name]['none']['final_error']:.4f}", flush=True)
    return {
        "env": env_id,
        "dataset": str(data_dir / f"{env_id}.hdf5"),
        "rows": rows,
        **provenance(),
    }


def _setup(r: dict) -> str:
    first = next(iter(r["rows"].values()))["none"]
    return f"{first['starts']} starts, {first['steps']} steps, M = {first['stride']}"


def write_report() -> None:
    lines = [
        "# Maze2D: the inverse dynamics on driven paths",
        "",
        "Written by `benchmarks/maze2d_tracking.py` (ctp.eval.tracking). From dataset states, the",
        "inverse dynamics alone drives the ball with a_j = h(s_now, s_{k+j+M}), the dataset's own",
        "state M steps ahead as the target (a perfect planner replanning every step). Distance from",
        "the ball to the dataset's path, mean over all steps and at the last step; *lost*: share",
        "of starts ending farther than 0.5. Noise: Gaussian, raw units, on every target.",
        "",
    ]
    lines += maze_sections(
        OUT,
        _setup,
        ["inverse dynamics", "target noise", "mean error", "final error", "lost"],
        lambda r: [
            [
                name,
                label,
                f"{m['mean_error']:.4f}",
                f"{m['final_error']:.4f}",
                f"{100 * m['lost']:.0f} %",
            ]
            for name, by_noise in r["rows"].items()
            for label, m in by_noise.items()
        ],
    )
    _write(REPORT, "\n".join(lines))


def main() -> None:
    parser = maze_runs_parser(__doc__.split("\n\n")[0], starts=200, steps=60)
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    args = parser.parse_args()
    if not args.report_only:
        env_id = checked_maze_runs(parser, args, CHECKPOINTS)
        if args.starts < 1 or args.steps < 1:
            parser.error("--starts and --steps must be positive")
        result = measure(env_id, args.runs, args.data_dir, args.starts, args.steps)
        OUT.mkdir(parents=True, exist_ok=True)
        _write(OUT / f"{env_id}.json", json.dumps(result, indent=2))
    write_report()


if __name__ == "__main__":
    main()
