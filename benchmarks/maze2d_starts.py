"""Where Maze2D episodes lose their score, by start: every evaluation of a checkpoint set split
by how far each episode's start cell is from the goal cell, beside the dataset's own pace.

The data's pace: D4RL's waypoint controller, in the maze's dataset (`--data-dir`), takes L(d)
steps (median) over a per-target episode whose start and end cells are d moves apart
(`MazeLayout.cell_distances`). An agent that reaches the goal at that pace from an evaluation
start d cells away and stays there scores T - L(d) (T the episode length): the "data pace"
score, a yardstick of how fast the data moves, not a bound (a planner can cut corners the
controller's waypoints do not). The starts are the evaluations' own (episode i resets with seed
i). For each evaluation of the set (50 candidates; one candidate on the same seeds), per band of
distances: episodes, success, score, the data-pace score of the same starts, the median first
arrival and the median pace (first arrival / L(d), 1.0 the data's speed). For the settings of
at most `--plan-nfe` network evaluations a decision, each episode's first decision is planned
again as the evaluation drew it (its noise seed, the same candidates and critic): the step at
which the chosen plan first enters the goal cell (jump index x M), and how much later the
agent really arrived; and that plan driven open loop by the inverse dynamics, with no
replanning (ctp.eval.tracking.follow_plans): whether and when the ball enters the goal disc,
and how far it is from the plan at the jump boundaries. One JSON per set under
benchmarks/results/maze2d-starts/, the tables in benchmarks/results/maze2d-starts.md.

    python benchmarks/maze2d_starts.py --maze large --data-dir data
    python benchmarks/maze2d_starts.py --report-only
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from maze2d import (
    CHECKPOINTS,
    RESULTS,
    _first_evaluations,
    _one_candidate_sweep,
    _write,
    checked_maze_runs,
    maze_runs_parser,
    maze_sections,
    preset_sets,
)

OUT = RESULTS / "maze2d-starts"
REPORT = RESULTS / "maze2d-starts.md"
BANDS = [(0, 3), (4, 7), (8, 11), (12, 99)]  # cells from the start cell to the goal cell
MIN_EPISODES = 10  # fewer data episodes at a distance d: L(d) = d x the median steps per cell


def data_pace(layout, episodes) -> tuple[dict[int, float], float]:
    """({d: L(d)}, median steps per cell) of the data's per-target episodes (the last one,
    cut by the end of the data, left out): L(d) the median length of those whose start and end
    cells are d moves apart."""
    dist = layout.cell_distances
    lengths: dict[int, list[int]] = {}
    for e in episodes[:-1]:
        a, b = (layout.cell_index(tuple(layout.cell_of(e.observations[i, :2]))) for i in (0, -1))
        lengths.setdefault(int(dist[a, b]), []).append(len(e.observations))
    per_cell = float(np.median([n / d for d, ns in lengths.items() if d > 0 for n in ns]))
    return {d: float(np.median(ns)) for d, ns in lengths.items() if len(ns) >= MIN_EPISODES}, (
        per_cell
    )


def pace_of(paces: dict[int, float], per_cell: float, d: int) -> float:
    """L(d), or d x steps per cell where the data has too few episodes at d."""
    return paces.get(d, d * per_cell)


def goal_distances(layout, q: np.ndarray) -> np.ndarray:
    """(...,) cells from each D4RL-frame position q (..., 2) to the goal cell; -1 in a wall."""
    goal = layout.cell_distances[layout.cell_index(layout.goal_cell)]  # (K,)
    lookup = np.full(layout.walls.shape, -1, dtype=np.int64)  # (H, W)
    lookup[tuple(layout.free_cells.T)] = goal
    cells = np.clip(layout.cell_of(q), 0, np.array(layout.walls.shape) - 1)  # (..., 2)
    return lookup[cells[..., 0], cells[..., 1]]


def starts(env_id: str, seeds: int) -> np.ndarray:
    """(seeds, obs_dim): the evaluation starts, env.reset(seed=s) for s = 0 .. seeds-1."""
    from ctp.envs.registry import get_task

    env = get_task(env_id).make_env()
    out = np.stack([env.reset(seed=s)[0] for s in range(seeds)])
    env.close()
    return out


def first_plans(models, r: dict, observations: np.ndarray) -> np.ndarray:
    """(n, H, D) raw states: episode i's first chosen plan as evaluation r drew it (its
    sampler, steps and candidates, noise seed noise_seed(seed, i, 0))."""
    from ctp.eval.rollout import noise_seed
    from ctp.planning.planner import Planner

    planner = Planner(models, sampler=r["sampler"], steps=r["steps"], candidates=r["candidates"])
    return np.stack(
        [
            planner.plan(obs[None], seeds=[noise_seed(r["seed"], i, 0)]).plans[0]
            for i, obs in enumerate(observations)
        ]
    )


def planned_arrival(layout, plan: np.ndarray, stride: int) -> int | None:
    """The env step (jump index x M) at which a plan (H, D) first enters the goal cell."""
    inside = np.flatnonzero(goal_distances(layout, plan[:, :2]) == 0)
    return int(inside[0]) * stride if len(inside) else None


def _median(x: np.ndarray) -> float | None:
    return float(np.median(x)) if len(x) else None


def _summary(idx, r: dict, d, pace, ceiling, planned: dict | None) -> dict:
    """One band's row: the episodes idx of evaluation r; d, pace and ceiling per start (n,)."""
    first = np.array([r["episode_first_reward_steps"][i] for i in idx], dtype=object)
    arrived = np.array([f is not None for f in first], dtype=bool)
    steps = first[arrived].astype(float)
    far = d[idx][arrived] > 0
    row = {
        "episodes": len(idx),
        "success": float(np.mean([r["episode_successes"][i] for i in idx])),
        "score": float(np.mean([r["episode_scores"][i] for i in idx])),
        "data_pace_score": float(ceiling[idx].mean()),
        "first_arrival": _median(steps),
        "pace": _median(steps[far] / pace[idx][arrived][far]),
    }
    if planned is not None:
        plan = np.array([planned["planned"][i] for i in idx], dtype=object)
        ok = (d[idx] > 0) & np.array([p is not None and p > 0 for p in plan])
        both = ok & arrived
        row["planned_arrival"] = _median(plan[ok].astype(float))
        row["arrival_over_planned"] = _median(first[both].astype(float) / plan[both].astype(float))
        moved = d[idx] > 0  # starts in another cell than the goal's
        followed = np.array([planned["arrival"][i] for i in idx], dtype=object)[moved]
        reached = np.array([f is not None for f in followed], dtype=bool)
        off = [planned["off_plan"][i] for i in idx[moved] if planned["off_plan"][i] is not None]
        row["open_loop_arrives"] = float(reached.mean()) if moved.any() else None
        row["open_loop_arrival"] = _median(followed[reached].astype(float))
        row["off_plan"] = float(np.mean(off)) if off else None
    return row


def _label(r: dict) -> str:
    what = "CTP" if r["sampler"] == "ctm" else "diffusion K ="
    return f"{what} {r['steps']}, N = {r.get('candidates', 50)}"


def measure(env_id: str, name: str, data_dir: Path, plan_nfe: int = 3) -> dict:
    """The set's evaluations by start distance, and the data's pace, as one JSON object."""
    from ctp.data.loading import load_dataset
    from ctp.envs.maze2d import GOAL_RADIUS, MAZE_OF_TASK, MAZES
    from ctp.envs.registry import get_task
    from ctp.eval.tracking import follow_plans, inverse_dynamics_act
    from ctp.models import load_run
    from ctp.provenance import provenance

    task, layout = get_task(env_id), MAZES[MAZE_OF_TASK[env_id]]
    path = data_dir / f"{env_id}.hdf5"
    dataset = load_dataset(path, max_episode_steps=task.max_episode_steps)
    paces, per_cell = data_pace(layout, dataset.episodes)
    runs = [
        r
        for r in [*_first_evaluations(name), *_one_candidate_sweep(name).values()]
        if r.get("seed", 0) == 0
    ]
    if not runs:
        raise SystemExit(f"{name}: no evaluation from seed 0 in benchmarks/results/maze2d/")
    observations = starts(env_id, max(r["episodes"] for r in runs))  # (n, obs_dim)
    d = goal_distances(layout, observations[:, :2])  # (n,)
    models = load_run(CHECKPOINTS / name) if (CHECKPOINTS / name).is_dir() else None
    pace = np.array([pace_of(paces, per_cell, int(x)) for x in d])  # (n,)
    ceiling = task.normalized_score(task.max_episode_steps - pace * (d > 0))  # (n,), D4RL's
    rows = {}
    for r in runs:
        n, r = r["episodes"], {"candidates": 50, "seed": 0} | r
        planned = None
        if models is not None and r["nfe_per_decision"] <= plan_nfe:
            stride = models.config.data.stride
            plans = first_plans(models, r, observations[:n])  # (n, H, D)
            planned = follow_plans(
                task.make_env,
                range(n),
                plans,
                inverse_dynamics_act(models),
                stride=stride,
                goal=layout.goal,
                radius=GOAL_RADIUS,
                max_steps=task.max_episode_steps,
            )
            planned["planned"] = [planned_arrival(layout, plan, stride) for plan in plans]
        bands = {
            f"{lo}-{hi}" if hi < 99 else f"{lo}+": _summary(idx, r, d, pace, ceiling, planned)
            for lo, hi in BANDS
            if len(idx := np.flatnonzero((d[:n] >= lo) & (d[:n] <= hi)))
        }
        rows[_label(r)] = {"all": _summary(np.arange(n), r, d, pace, ceiling, planned), **bands}
    return {
        "env": env_id,
        "set": name,
        "dataset": str(path),
        "data_steps_per_cell": per_cell,
        "data_pace_steps": {str(k): v for k, v in sorted(paces.items())},
        "start_distances": d.tolist(),
        "plan_nfe": plan_nfe,
        "rows": rows,
        **provenance(),
    }


def _cell(x, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def _percent(x) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _head(r: dict) -> str:
    d = np.asarray(r["start_distances"])
    return (
        f"set `{r['set']}`; the data's controller ({r['dataset']}) takes "
        f"{r['data_steps_per_cell']:.1f} steps per cell (median); starts (seeds 0-{len(d) - 1}) "
        f"{d.mean():.1f} cells from the goal on average"
    )


def write_report() -> None:
    lines = [
        "# Maze2D: scores by start",
        "",
        "Written by `benchmarks/maze2d_starts.py`. Each evaluation's episodes split by the",
        "maze distance (cells) from the start to the goal. *Data pace*: the D4RL score of an agent",
        "that arrives as fast as the dataset's controller moves (its median episode length per",
        "cell distance) and stays, on the same starts: how fast the data moves, not a bound.",
        "*Pace*: median first arrival over the data's time for that distance (1.00 = the data's",
        "speed, below it faster), over the episodes that arrive from another cell. *Planned*:",
        "median step at which the first decision's chosen plan enters the goal cell (settings of",
        "at most the file's `plan_nfe` network evaluations a decision; '-' for the others);",
        "*arrived / planned*: median of the real first arrival over it. *Open loop*: that",
        "plan driven by the inverse dynamics with no replanning, a = h(s, the plan M steps on):",
        "share of the starts (from another cell) whose ball enters the goal disc, and the median",
        "step it does; *off plan*: the ball's mean distance from the plan at the jump boundaries.",
        "",
    ]
    lines += maze_sections(
        OUT,
        _head,
        [
            "evaluation",
            "cells to goal",
            "episodes",
            "success",
            "score",
            "data pace",
            "first arrival",
            "pace",
            "planned",
            "arrived / planned",
            "open loop arrives",
            "open loop arrival",
            "off plan",
        ],
        lambda r: [
            [
                label,
                band,
                str(m["episodes"]),
                f"{100 * m['success']:.0f} %",
                f"{m['score']:.1f}",
                f"{m['data_pace_score']:.1f}",
                _cell(m["first_arrival"], ".0f"),
                _cell(m["pace"], ".2f"),
                _cell(m.get("planned_arrival"), ".0f"),
                _cell(m.get("arrival_over_planned"), ".2f"),
                _percent(m.get("open_loop_arrives")),
                _cell(m.get("open_loop_arrival"), ".0f"),
                _cell(m.get("off_plan"), ".2f"),
            ]
            for label, row in r["rows"].items()
            for band, m in row.items()
        ],
    )
    _write(REPORT, "\n".join(lines))


def main() -> None:
    parser = maze_runs_parser(__doc__.split("\n\n")[0], starts=None, steps=None)
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    parser.add_argument(
        "--plan-nfe", type=int, default=3, help="replan first decisions up to this NFE"
    )
    args = parser.parse_args()
    if not args.report_only:
        env_id = checked_maze_runs(parser, args, CHECKPOINTS)
        names = args.runs or [preset_sets().get(env_id)]
        if names == [None]:
            parser.error(f"no {env_id} set trained as the preset: name one with --runs")
        path = args.data_dir / f"{env_id}.hdf5"
        if not path.is_file():
            parser.error(f"{path} not found: `ctp data generate {env_id} --out {path}`")
        OUT.mkdir(parents=True, exist_ok=True)
        for name in names:
            result = measure(env_id, name, args.data_dir, args.plan_nfe)
            _write(OUT / f"{name}.json", json.dumps(result, indent=2))
    write_report()


if __name__ == "__main__":
    main()
