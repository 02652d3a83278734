"""Where Maze2D episodes end: every evaluation that kept each episode's final state
(`episode_final_states`), split by where the ball is at the episode's last step.

The evaluations are those of benchmarks/results/maze2d/ that kept final states (every one since
they were kept), and reruns of earlier ones under benchmarks/results/maze2d-endings/, written
with `ctp evaluate ... --out benchmarks/results/maze2d-endings/<run>-<evaluation>.json`
(`<evaluation>` as in results/maze2d: ctm-1, diffusion-20, with -n1 for one candidate). An
episode ends in the goal disc (within GOAL_RADIUS of the goal: D4RL's reward), or outside it
having been in it before (it left), or without ever arriving. The endings outside the disc are
counted by cell, with the cells from the goal, the ball's median distance from a wall
(BALL_RADIUS 0.1: pressed against one) and its median speed. A rerun's per-episode scores
are compared with the committed evaluation of the same setting in results/maze2d on the
episodes both ran: equal where the rerun drove the same episodes (on another CPU model a few
diverge, float rounding amplified by the closed loop). The report is
benchmarks/results/maze2d-endings.md.

    python benchmarks/maze2d_endings.py
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from maze2d import RESULTS, _evaluation, _write
from maze2d_choice import label as choice_label
from maze2d_starts import goal_distances

OUT = RESULTS / "maze2d-endings"  # reruns, with final states, of evaluations committed before
EVALUATIONS = RESULTS / "maze2d"
REPORT = RESULTS / "maze2d-endings.md"
TOP = 6  # cells listed per evaluation
NAME = re.compile(r"^(?P<run>.+)-(?P<evaluation>ctm-\d+|diffusion-\d+)(?P<tail>-n1)?$")


def label(r: dict) -> str:
    """'CTP 1 step, N = 50' or 'diffusion K = 20, N = 1' (maze2d_choice's labels)."""
    return choice_label(r["sampler"], int(r["steps"]), int(r["candidates"]))


def endings(r: dict) -> dict:
    """The evaluation `r`'s episodes by ending: in the goal disc, outside it after arriving,
    outside it never having arrived (counts and mean scores), and the outside endings by cell."""
    from ctp.envs.maze2d import GOAL_RADIUS, MAZE_OF_TASK, MAZES
    from ctp.eval.maze_plans import wall_clearance

    layout = MAZES[MAZE_OF_TASK[r["env"]]]
    kept = [i for i, s in enumerate(r["episode_final_states"]) if s is not None]
    if not kept:
        raise ValueError(f"{r['env']} {label(r)}: no episode kept its final state")
    final = np.asarray([r["episode_final_states"][i] for i in kept])  # (n, D)
    q, v = final[:, :2], final[:, 2:4]  # (n, 2) each
    scores = np.asarray(r["episode_scores"])[kept]  # (n,)
    arrived = np.asarray([r["episode_first_reward_steps"][i] is not None for i in kept])
    near = np.linalg.norm(q - layout.goal, axis=-1) <= GOAL_RADIUS  # (n,)
    cells, dist = layout.cell_of(q), goal_distances(layout, q)  # (n, 2), (n,)
    clearance, speed = wall_clearance(q, layout), np.linalg.norm(v, axis=-1)  # (n,) each

    def group(mask: np.ndarray) -> dict:
        return {"episodes": int(mask.sum()), "mean_score": _mean(scores[mask])}

    outside = []
    for cell in {tuple(int(c) for c in rc) for rc in cells[~near]}:
        at = ~near & (cells == cell).all(axis=-1)
        outside.append(
            {
                "cell": list(cell),
                "cells_from_goal": int(dist[at][0]),
                "arrived_before": int(arrived[at].sum()),
                "median_clearance": float(np.median(clearance[at])),
                "median_speed": float(np.median(speed[at])),
            }
            | group(at)
        )
    outside.sort(key=lambda c: (-c["episodes"], c["cells_from_goal"], c["cell"]))
    return {
        "episodes": len(kept),
        "without_final_state": len(r["episode_final_states"]) - len(kept),
        "in_goal_disc": group(near),
        "left_the_goal": group(~near & arrived),
        "never_arrived": group(~near & ~arrived),
        "outside_by_cell": outside,
    }


def _mean(x: np.ndarray) -> float | None:
    return float(x.mean()) if x.size else None


def committed_check(path: Path, r: dict) -> str:
    """How this evaluation's scores compare with the committed one of the same setting."""
    m = NAME.match(path.stem)
    committed = m and _evaluation(m["run"], m["evaluation"], m["tail"] or "")
    if not committed:
        return "no committed evaluation of this setting in results/maze2d"
    if committed.get("seed") != r.get("seed"):
        return f"the committed evaluation has seed {committed.get('seed')}, this one {r['seed']}"
    n = min(len(committed["episode_scores"]), len(r["episode_scores"]))
    equal = sum(
        a == b
        for a, b in zip(committed["episode_scores"][:n], r["episode_scores"][:n], strict=True)
    )
    source = committed.get("borrowed_from", m["run"])
    return (
        f"episode scores equal to the committed evaluation's (`{source}-{m['evaluation']}"
        f"{m['tail'] or ''}.json`, {committed['device']}) on {equal} of the {n} episodes both ran"
    )


def _score(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def section(path: Path, r: dict, rerun: bool) -> list[str]:
    e = endings(r)
    s = r["normalized_score"]
    lines = [
        f"## {r['env']}, {label(r)}",
        "",
        f"`{path.name}`: {s['mean']:.1f} ± {s['stderr']:.1f} over {e['episodes']} episodes"
        + (
            f" ({e['without_final_state']} without a final state)"
            if e["without_final_state"]
            else ""
        )
        + (f"; {committed_check(path, r)}" if rerun else "")
        + f". `{r['command']}` at {r['git_commit'][:7]}, "
        f"{r['device']}, {r['date'][:10]}.",
        "",
        "| ending | episodes | mean score |",
        "|---|---|---|",
    ]
    for key, name in (
        ("in_goal_disc", "in the goal disc"),
        ("left_the_goal", "outside it, having arrived before"),
        ("never_arrived", "outside it, never having arrived"),
    ):
        lines.append(f"| {name} | {e[key]['episodes']} | {_score(e[key]['mean_score'])} |")
    lines += [
        "",
        "| final cell outside the goal disc | cells from the goal | episodes | arrived before "
        "| mean score | median wall clearance | median speed |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in e["outside_by_cell"][:TOP]:
        lines.append(
            f"| ({c['cell'][0]}, {c['cell'][1]}) | {c['cells_from_goal']} | {c['episodes']} | "
            f"{c['arrived_before']} | {_score(c['mean_score'])} | {c['median_clearance']:.2f} | "
            f"{c['median_speed']:.2f} |"
        )
    rest = e["outside_by_cell"][TOP:]
    if rest:
        lines.append(
            f"| {len(rest)} other cells | - | {sum(c['episodes'] for c in rest)} | "
            f"{sum(c['arrived_before'] for c in rest)} | - | - | - |"
        )
    return [*lines, ""]


def evaluations() -> list[tuple[Path, dict, bool]]:
    """(path, results, rerun) of every evaluation with final states: those of results/maze2d
    that kept any, then every rerun in OUT (which must have kept them: ValueError)."""
    found = []
    for path in sorted(EVALUATIONS.glob("*.json")):
        r = json.loads(path.read_text())
        if any(s is not None for s in r.get("episode_final_states", [])):
            found.append((path, r, False))
    for path in sorted(OUT.glob("*.json")):
        r = json.loads(path.read_text())
        if "episode_final_states" not in r:
            raise ValueError(f"{path} keeps no final states (an evaluation before they were kept)")
        found.append((path, r, True))
    return found


def write_report() -> None:
    lines = [
        "# Maze2D: where episodes end",
        "",
        "Written by `python benchmarks/maze2d_endings.py` from every evaluation that kept each",
        "episode's final state: those in `benchmarks/results/maze2d/` and the reruns in",
        "`benchmarks/results/maze2d-endings/`. An episode ends in the goal disc (D4RL's reward",
        "radius 0.5), outside it after arriving (it left), or outside it never having arrived;",
        "the endings outside are counted by cell (row, column), with the ball's median distance",
        "from a wall (0.10 is its radius: pressed against one) and its median speed at the last",
        "step. Mean scores are D4RL's normalised scores of those episodes.",
        "",
    ]
    found = evaluations()
    for path, r, rerun in sorted(found, key=lambda f: (f[1]["env"], f[0].name)):
        lines += section(path, r, rerun)
    _write(REPORT, "\n".join(lines))


def main() -> None:
    import argparse

    argparse.ArgumentParser(description=__doc__.split("\n\n")[0]).parse_args()
    try:
        if not evaluations():
            raise ValueError(f"no evaluation in {EVALUATIONS} or {OUT} kept its final states")
        write_report()
    except ValueError as err:
        raise SystemExit(f"maze2d_endings.py: {err}") from None
    print(f"wrote {REPORT}")


if __name__ == "__main__":
    main()
