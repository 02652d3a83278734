"""Holding the Maze2D goal (ctp.eval.hold): the second half of an episode, on its own.

For each run: `--starts` balls placed near the goal (U(-0.3, 0.3) off it per coordinate,
velocity N(0, 0.5^2); the same for every run of a maze), `--steps` environment steps with
(1) the inverse dynamics alone, its target the goal at rest, and (2) the planner in each
setting of SETTINGS; the share of steps inside the goal disc (D4RL's reward), and for the
planner how far its planned s_{k+M} is from the goal. One JSON per maze under
benchmarks/results/maze2d-hold/, the table in benchmarks/results/maze2d-hold.md.

    python benchmarks/maze2d_hold.py --maze large \\
        --runs maze2d-large-v1-goal_inpainting-teacher10000-id20000-idnoise0.05
    python benchmarks/maze2d_hold.py --report-only
"""

from __future__ import annotations

import json

from maze2d import CHECKPOINTS, RESULTS, _write, checked_maze_runs, maze_runs_parser, maze_sections

OUT = RESULTS / "maze2d-hold"
REPORT = RESULTS / "maze2d-hold.md"
# (sampler, steps, candidates): the benchmark's planner, the same without the critic's choice
# (one candidate), and the teacher's one-step mean plan.
SETTINGS = [("ctm", 1, 50), ("ctm", 1, 1), ("diffusion", 1, 50)]
ALONE = "inverse dynamics alone, target: the goal at rest"


def _setting(sampler: str, steps: int, candidates: int) -> str:
    if sampler == "ctm":
        return f"planner, CTP {steps} step{'s' * (steps > 1)}, N = {candidates}"
    return f"planner, diffusion K = {steps}, N = {candidates}"


def measure(env_id: str, runs: list[str], starts: int, steps: int, seed: int = 0) -> dict:
    """Every run's hold on one maze, as one JSON object."""
    from ctp.envs.maze2d import goal_state
    from ctp.envs.registry import get_task
    from ctp.eval.hold import hold, hold_starts
    from ctp.eval.tracking import inverse_dynamics_act
    from ctp.models import load_run
    from ctp.planning.planner import Planner
    from ctp.provenance import provenance

    task, goal = get_task(env_id), goal_state(env_id)
    qpos, qvel = hold_starts(goal[:2], starts, seed=seed)
    rows = {}
    for name in runs:
        models = load_run(CHECKPOINTS / name)
        row = {
            ALONE: hold(
                task.make_env, qpos, qvel, goal, steps=steps, act=inverse_dynamics_act(models)
            )
        }
        for sampler, k, n in SETTINGS:
            planner = Planner(models, sampler=sampler, steps=k, candidates=n, seed=seed)
            row[_setting(sampler, k, n)] = hold(
                task.make_env, qpos, qvel, goal, steps=steps, planner=planner
            )
        rows[name] = row
        print(f"{name}: " + ", ".join(f"{r['hold']:.3f}" for r in row.values()), flush=True)
    return {
        "env": env_id,
        "starts": starts,
        "steps": steps,
        "seed": seed,
        "start_offset": 0.3,
        "start_speed": 0.5,
        "rows": rows,
        **provenance(),
    }


def _distances(r: dict) -> str:
    if "chosen_next_distance" not in r:
        return "-"
    keys = ("chosen_next_distance", "candidate_next_distance", "nearest_next_distance")
    return " / ".join(f"{r[k]:.2f}" for k in keys)


def write_report() -> None:
    lines = [
        "# Maze2D: holding the goal",
        "",
        "Written by `benchmarks/maze2d_hold.py` (ctp.eval.hold). Balls placed near the goal",
        "(U(-0.3, 0.3) off it per coordinate, velocity N(0, 0.5^2)), then stepped with the",
        "inverse dynamics alone (its target the goal at rest) or with the planner. *Hold*: share",
        "of the steps inside the goal disc (D4RL's reward), mean ± s.e. over the starts.",
        "*s_(k+M) from the goal*: distance from the goal to the planned next state, of the",
        "critic's choice / mean over the N candidates / nearest candidate, averaged over the",
        "decisions (the disc's radius is 0.5).",
        "",
    ]
    lines += maze_sections(
        OUT,
        lambda r: f"{r['starts']} starts, {r['steps']} steps",
        ["set", "controller", "hold", "s_(k+M) from the goal: chosen / mean / nearest"],
        lambda r: [
            [f"`{name}`", label, f"{m['hold']:.3f} ± {m['hold_se']:.3f}", _distances(m)]
            for name, row in r["rows"].items()
            for label, m in row.items()
        ],
    )
    _write(REPORT, "\n".join(lines))


def main() -> None:
    parser = maze_runs_parser(__doc__.split("\n\n")[0], starts=20, steps=300)
    args = parser.parse_args()
    if not args.report_only:
        env_id = checked_maze_runs(parser, args, CHECKPOINTS)
        if args.starts < 2 or args.steps < 1:
            parser.error("--starts must be at least 2 (for a standard error), --steps positive")
        result = measure(env_id, args.runs, args.starts, args.steps)
        OUT.mkdir(parents=True, exist_ok=True)
        _write(OUT / f"{env_id}.json", json.dumps(result, indent=2))
    write_report()


if __name__ == "__main__":
    main()
