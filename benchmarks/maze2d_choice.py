"""The critic's choice, replayed: where an agent that picks among N plans goes wrong on Maze2D.

For one run and a few evaluation episodes (`--episodes`, indices of the evaluation with
`--seed`), each planner setting of `--settings` replays the episodes exactly as `ctp evaluate`
ran them (the same reset seed and the same per-step noise seeds, so the same decisions) and
keeps the whole trajectory. The trajectory gives the arrival step, the cells from the goal
along the way and where the ball stood still outside the goal. Every `--probe-every` steps the
state the agent was in is planned again by every setting (with that step's noise seed: for the
setting that drove the trajectory, the decision it made there), and the candidates are measured
against the maze: the cells from the goal of plan[1] (the state the inverse dynamics steers to),
whether the first chord s -> plan[1] or any chord is blocked (comes closer to a wall than the
ball's radius and than its start already is: it cuts through a wall or clips a corner; a ball
pressed against a wall is not blocked by moving off it), and the length of the first jump, for
the critic's choice and for the average candidate. Settings of `--probe-settings` only plan
at the probed states, with no replay of their own (for settings too slow to replay). One JSON
per check under benchmarks/results/maze2d-choice/, named by `--name` (the maze's env id if
none), the tables in benchmarks/results/maze2d-choice.md.

    python benchmarks/maze2d_choice.py --maze large --episodes 3 28 --runs \\
        maze2d-large-v1-goal_inpainting-teacher10000-id20000-idnoise0.05-student1000-adaptivedsm-absorbing-critic50000
    python benchmarks/maze2d_choice.py --maze large --episodes 0 25 26 \\
        --settings ctm:1:50 diffusion:1:50 --probe-settings diffusion:20:50 \\
        --name maze2d-large-v1-teacher30000 --runs \\
        maze2d-large-v1-goal_inpainting-teacher30000-id20000-idnoise0.05-student1000-adaptivedsm-absorbing-critic50000
    python benchmarks/maze2d_choice.py --report-only
"""

from __future__ import annotations

import json
import re

import numpy as np

from maze2d import CHECKPOINTS, RESULTS, _write, checked_maze_runs, maze_runs_parser
from maze2d_starts import goal_distances

OUT = RESULTS / "maze2d-choice"
REPORT = RESULTS / "maze2d-choice.md"
EVALUATIONS = RESULTS / "maze2d"
# (sampler, steps, candidates): the teacher's 20 Heun steps choosing among 50 plans and taking
# its one plan, and the benchmark's planner (CTP 1 step, 50 candidates).
SETTINGS = [("diffusion", 20, 50), ("diffusion", 20, 1), ("ctm", 1, 50)]
STILL_SPEED = 0.1  # |qvel| below this outside the goal disc counts as standing still
MEASURES = ("next_cells", "first_chord_blocked", "blocked", "first_jump")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def label(sampler: str, steps: int, candidates: int) -> str:
    if sampler == "ctm":
        return f"CTP {steps} step{'s' * (steps > 1)}, N = {candidates}"
    return f"diffusion K = {steps}, N = {candidates}"


def parse_setting(text: str) -> tuple[str, int, int]:
    """'diffusion:20:50' -> ('diffusion', 20, 50)."""
    parts = text.split(":")
    positive = all(n.isdigit() and int(n) > 0 for n in parts[1:])
    if len(parts) != 3 or parts[0] not in ("ctm", "diffusion") or not positive:
        raise ValueError(f"setting {text!r} is not sampler:steps:candidates (e.g. ctm:1:50)")
    return parts[0], int(parts[1]), int(parts[2])


def runs_of(values) -> list[list[int]]:
    """Run-length code of a 1-D integer sequence: [[value, count], ...] in order."""
    out: list[list[int]] = []
    for v in np.asarray(values).tolist():
        if out and out[-1][0] == v:
            out[-1][1] += 1
        else:
            out.append([int(v), 1])
    return out


def longest_stay(
    cells_rc: np.ndarray, cells: np.ndarray, still: np.ndarray, clearance: np.ndarray
) -> dict | None:
    """The longest unbroken stay in one cell other than the goal cell: the cell (row, col), its
    cells from the goal, the stay's first step and length, the steps of it standing still and
    the ball's median wall clearance (about BALL_RADIUS: pressed against a wall). cells_rc
    (T + 1, 2) the visited cells, cells and clearance (T + 1,) theirs."""
    key = cells_rc[:, 0] * 1000 + cells_rc[:, 1]  # (T + 1,) one integer per cell
    best, start = None, 0
    for _, count in runs_of(key):
        if cells[start] != 0 and (best is None or count > best["steps"]):
            best = {
                "cell": [int(v) for v in cells_rc[start]],
                "cells_from_goal": int(cells[start]),
                "first_step": start,
                "steps": count,
                "still": int(still[start : start + count].sum()),
                "clearance": float(np.median(clearance[start : start + count])),
            }
        start += count
    return best


def trajectory_summary(observations: np.ndarray, layout, goal_radius: float) -> dict:
    """What one executed trajectory (T + 1, D) did: arrival, cells from the goal, stillness."""
    from ctp.eval.maze_plans import wall_clearance

    q, v = observations[:, :2], observations[:, 2:4]  # (T + 1, 2) each
    cells = goal_distances(layout, q)  # (T + 1,)
    near = np.linalg.norm(q - layout.goal, axis=-1) <= goal_radius  # (T + 1,)
    still = (np.linalg.norm(v, axis=-1) < STILL_SPEED) & ~near
    clearance = wall_clearance(q, layout)  # (T + 1,)
    return {
        "longest_stay": longest_stay(layout.cell_of(q), cells, still, clearance),
        "steps": len(observations) - 1,
        "arrival_step": int(np.argmax(near)) if near.any() else None,
        "start_cells": int(cells[0]),
        "closest_cells": int(cells.min()),
        "final_cells": int(cells[-1]),
        "steps_in_goal_disc": int(near[1:].sum()),
        "steps_still_outside_goal": int(still[1:].sum()),
        "cells_from_goal": runs_of(cells),
    }


def candidate_measures(plans: np.ndarray, values: np.ndarray, best: int, layout) -> dict:
    """One decision's candidates (N, H, D raw) against the maze: for the critic's choice and on
    average over the N, plan[1]'s cells from the goal, the first chord and any chord blocked
    (0 or 1: ctp.eval.maze_plans.chords_blocked), the first jump's length; and the chosen
    value minus the median value."""
    from ctp.eval.maze_plans import chords_blocked

    q = plans[:, :, :2]  # (N, H, 2)
    blocked = chords_blocked(q, layout)  # (N, H - 1)
    per = {
        "next_cells": goal_distances(layout, q[:, 1]).astype(float),  # (N,)
        "first_chord_blocked": blocked[:, 0].astype(float),
        "blocked": blocked.any(axis=-1).astype(float),
        "first_jump": np.linalg.norm(q[:, 1] - q[:, 0], axis=-1),
    }
    out = {f"chosen_{k}": float(x[best]) for k, x in per.items()}
    out |= {f"mean_{k}": float(x.mean()) for k, x in per.items()}
    out["value_chosen_minus_median"] = float(values[best] - np.median(values))
    return out


def committed_scores(run: str, sampler: str, steps: int, candidates: int, seed: int):
    """Per-episode normalized scores of the committed evaluation of `run` in this setting, or
    None where there is none: the replay must reproduce them."""
    suffix = "" if candidates == 50 else f"-n{candidates}"
    path = EVALUATIONS / f"{run}-{sampler}-{steps}{suffix}.json"
    if not path.is_file():
        return None
    r = json.loads(path.read_text())
    if r.get("seed") != seed or r.get("candidates") != candidates:
        return None
    return r["episode_scores"]


def decide(planner, s: np.ndarray, noise: int) -> tuple[np.ndarray, np.ndarray, int]:
    """One decision at state s (D,) with noise seed `noise`: raw candidates (N, H, D), values
    (N,) and the chosen index, the goal inpainted as the evaluation does."""
    from ctp.eval.rollout import goal_states

    goal = goal_states(np.asarray(planner.goal[:2])[None], s[None])  # (1, D)
    result = planner.plan(s[None], goal, seeds=[noise])
    flat = result.candidates[0].float().cpu().numpy()  # (N, H, D) normalised
    raw = np.asarray(planner.models.normalizers.states.unnormalize(flat))
    return raw, result.values[0].float().cpu().numpy(), int(result.best[0])


def replay(planner, env_id: str, episode: int, seed: int) -> tuple[np.ndarray, float]:
    """Evaluation episode `episode` run again as `ctp evaluate --seed seed` ran it: the
    observations (T + 1, D) and the normalized score."""
    from ctp.eval.rollout import evaluate

    done = evaluate(
        planner,
        env_id,
        episodes=episode + 1,
        num_envs=1,
        seed=seed,
        progress=False,
        record=episode + 1,
        goal_inpainting=True,
        episode_ids=[episode],
    )
    (rec,) = done.recordings
    return rec.observations, float(done.normalized_scores[0])


def measure_run(
    env_id: str,
    run: str,
    episodes: list[int],
    settings,
    probe_every: int,
    seed: int,
    probe_settings=(),
):
    """Every setting's replays of `episodes` on one run, and the decisions of every setting and
    every probe setting at the states each replay probed (means over the probes)."""
    from ctp.envs import maze2d
    from ctp.eval.rollout import noise_seed
    from ctp.models import load_run
    from ctp.planning.planner import Planner

    layout = maze2d.MAZES[maze2d.MAZE_OF_TASK[env_id]]
    models = load_run(CHECKPOINTS / run)
    planners = {
        label(*s): Planner(models, sampler=s[0], steps=s[1], candidates=s[2], seed=seed)
        for s in [*settings, *probe_settings]
    }
    replays, probes = {}, {}
    for setting in settings:
        name = label(*setting)
        committed = committed_scores(run, *setting, seed)
        replays[name] = {}
        for ep in episodes:
            observations, score = replay(planners[name], env_id, ep, seed)
            row = trajectory_summary(observations, layout, maze2d.GOAL_RADIUS)
            row["normalized_score"] = score
            row["evaluation_score"] = None if committed is None else committed[ep]
            replays[name][str(ep)] = row
            times = range(0, len(observations) - 1, probe_every)  # the probed decisions
            probes[f"{name}, episode {ep}"] = {
                other: _means(
                    [
                        candidate_measures(
                            *decide(p, observations[t], noise_seed(seed, ep, t)), layout
                        )
                        for t in times
                    ]
                )
                for other, p in planners.items()
            }
            print(f"{run} {name} episode {ep}: {score:.1f}", flush=True)
    return {"replays": replays, "probes": probes}


def _means(rows: list[dict]) -> dict:
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"probes": len(rows)}


def measure(
    env_id: str,
    runs: list[str],
    episodes: list[int],
    settings,
    probe_every: int,
    seed=0,
    probe_settings=(),
):
    """One check's JSON object: every run's replays and probes, with provenance."""
    from ctp.provenance import provenance

    return {
        "env": env_id,
        "seed": seed,
        "episodes": episodes,
        "probe_every": probe_every,
        "settings": [list(s) for s in settings],
        "probe_settings": [list(s) for s in probe_settings],
        "runs": {
            run: measure_run(env_id, run, episodes, settings, probe_every, seed, probe_settings)
            for run in runs
        },
        **provenance(),
    }


def _path(runs: list[list[int]], limit: int = 24) -> str:
    """Cells from the goal along a trajectory, runs shorter than 5 steps dropped: '7 (40) 6 ...'."""
    kept = [f"{v} ({n})" for v, n in runs if n >= 5]
    return " ".join(kept[:limit]) + (" ..." if len(kept) > limit else "")


def _stay(stay: dict | None) -> str:
    """'cell (6, 8), 2 from the goal: 310 steps from step 90, 56 still, 0.10 from a wall'."""
    if stay is None:
        return "-"
    return (
        f"cell ({stay['cell'][0]}, {stay['cell'][1]}), {stay['cells_from_goal']} from the goal: "
        f"{stay['steps']} steps from step {stay['first_step']}, {stay['still']} still, "
        f"{stay['clearance']:.2f} from a wall"
    )


def _score(row: dict) -> str:
    own = f"{row['normalized_score']:.1f}"
    if row["evaluation_score"] is None:
        return own
    return own + (
        "" if abs(row["evaluation_score"] - row["normalized_score"]) < 1e-6 else " (differs)"
    )


def write_report() -> None:
    lines = [
        "# Maze2D: the critic's choice, replayed",
        "",
        "Written by `benchmarks/maze2d_choice.py`. Each setting replays the named evaluation",
        "episodes exactly as `ctp evaluate` ran them (same reset and noise seeds; *(differs)*",
        "marks a score that does not match the committed evaluation's). *Replays*: arrival",
        "step (first inside the goal disc), cells from the goal at the start, closest, at the",
        "end, steps inside the disc, steps standing still (|v| < 0.1) outside it, the longest",
        "unbroken stay in one cell other than the goal's (with the ball's median distance from",
        "a wall: 0.10 is pressed against one), and the cells from the goal along the way",
        "(value (steps), stays under 5 steps dropped). *Probes*:",
        "every few steps of a replay the state is planned again by every setting with that",
        "step's noise seed; chosen / mean over the N candidates of plan[1]'s cells from the",
        "goal, of the first chord s -> plan[1] and of any chord being blocked (passing closer to",
        "a wall than the ball's radius 0.1 and than its start is: through a wall or a corner),",
        "and of the first jump's length; and the chosen value minus the median value.",
        "",
    ]
    for path in sorted(OUT.glob("*.json")):
        r = json.loads(path.read_text())
        named = "" if path.stem == r["env"] else f" (`{path.name}`)"
        lines += [
            f"## {r['env']}{named}",
            "",
            f"Episodes {', '.join(map(str, r['episodes']))} (seed {r['seed']}), probes every "
            f"{r['probe_every']} steps; `{r['command']}` at {r['git_commit'][:7]}, "
            f"{r['device']}, {r['date'][:10]}.",
            "",
        ]
        if r.get("probe_settings"):
            only = ", ".join(label(*s) for s in r["probe_settings"])
            lines += [f"Planned at the probed states only, no replay: {only}.", ""]
        for run, m in r["runs"].items():
            lines += [
                f"### `{run}`",
                "",
                "| replay | episode | score | arrival | cells start / closest / end | in disc "
                "| still outside | longest stay | cells from the goal (steps) |",
                "|---|---|---|---|---|---|---|---|---|",
            ]
            for name, eps in m["replays"].items():
                for ep, row in eps.items():
                    cells = f"{row['start_cells']} / {row['closest_cells']} / {row['final_cells']}"
                    lines.append(
                        f"| {name} | {ep} | {_score(row)} | {row['arrival_step']} | {cells} | "
                        f"{row['steps_in_goal_disc']} | {row['steps_still_outside_goal']} | "
                        f"{_stay(row['longest_stay'])} | {_path(row['cells_from_goal'])} |"
                    )
            lines += [
                "",
                "| states of | planned by | plan[1] cells | first chord blocked | any blocked "
                "| first jump | value - median |",
                "|---|---|---|---|---|---|---|",
            ]
            for states, by in m["probes"].items():
                for other, x in by.items():
                    pair = " | ".join(
                        f"{x['chosen_' + k]:.2f} / {x['mean_' + k]:.2f}" for k in MEASURES
                    )
                    lines.append(
                        f"| {states} ({x['probes']}) | {other} | {pair} | "
                        f"{x['value_chosen_minus_median']:.3f} |"
                    )
            lines.append("")
    _write(REPORT, "\n".join(lines))


def main() -> None:
    parser = maze_runs_parser(__doc__.split("\n\n")[0], starts=None, steps=None)
    parser.add_argument(
        "--episodes", type=int, nargs="+", default=[0], help="evaluation episodes to replay"
    )
    parser.add_argument("--seed", type=int, default=0, help="the evaluation's --seed")
    parser.add_argument("--probe-every", type=int, default=20, help="steps between probes")
    parser.add_argument(
        "--settings",
        nargs="+",
        default=[f"{s}:{k}:{n}" for s, k, n in SETTINGS],
        help="planner settings sampler:steps:candidates",
    )
    parser.add_argument(
        "--probe-settings",
        nargs="*",
        default=[],
        help="settings that plan at the probed states without replaying",
    )
    parser.add_argument("--name", help="the JSON's file name, no suffix (default: the env id)")
    args = parser.parse_args()
    if not args.report_only:
        env_id = checked_maze_runs(parser, args, CHECKPOINTS)
        if not args.runs:
            parser.error("--runs: name at least one run folder")
        from ctp.models import read_run_config

        flat = [
            r for r in args.runs if not read_run_config(CHECKPOINTS / r)[0].data.goal_inpainting
        ]
        if flat:
            parser.error(f"run {flat[0]} does not inpaint the goal: the replays need it")
        if min(args.episodes) < 0 or args.probe_every < 1:
            parser.error("--episodes must be 0 or more and --probe-every positive")
        name = env_id if args.name is None else args.name
        if not _NAME.fullmatch(name):
            parser.error(f"--name {name!r}: use letters, digits, '.', '_' and '-' only")
        try:
            settings = [parse_setting(s) for s in args.settings]
            probe_settings = [parse_setting(s) for s in args.probe_settings]
        except ValueError as err:
            parser.error(str(err))
        result = measure(
            env_id, args.runs, args.episodes, settings, args.probe_every, args.seed, probe_settings
        )
        OUT.mkdir(parents=True, exist_ok=True)
        _write(OUT / f"{name}.json", json.dumps(result, indent=2))
    write_report()


if __name__ == "__main__":
    main()
