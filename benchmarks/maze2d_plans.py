"""The Maze2D plan check (ctp.eval.maze_plans) on the benchmark's checkpoints, no rollout.

For each maze, checkpoint set (`benchmarks/maze2d.py --paths`) and planner setting (CTP 1, 2
steps; diffusion K = 1 ... 40 Heun steps): one decision from each of `--starts` start states
drawn as D4RL's reset draws them (the same states for every row), N = 50 candidates each, and
the share of candidates and of the critic's choices whose path passes through a wall. With
`--snapshots RUN` (a run of benchmarks/maze2d_scale.py) each kept teacher snapshot is checked
with diffusion K = `--snapshot-steps`, borrowing the critic and inverse dynamics of its base set
when the run has none yet, to show how plan quality follows the teacher's budget. The dataset's
own jump windows give the chord check's false-alarm rate. One JSON per check under
benchmarks/results/maze2d-plans/; the tables in benchmarks/results/maze2d-plans.md, the share
of valid chosen plans against steps in maze2d-plans.png.

    python benchmarks/maze2d_plans.py --mazes umaze medium large --paths goal_inpainting joined
    python benchmarks/maze2d_plans.py --mazes medium --snapshots maze2d-medium-v1-goal_inpainting-teacher30000
    python benchmarks/maze2d_plans.py --mazes medium --runs maze2d-medium-v1-goal_inpainting-teacher30000
    python benchmarks/maze2d_plans.py --report-only
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from maze2d import (
    CHECKPOINTS,
    DEFAULT_PATHS,
    MAZES,
    PLAN,
    RESULTS,
    RUNS,
    _split,
    _write,
    run_name,
)

OUT = RESULTS / "maze2d-plans"
REPORT = RESULTS / "maze2d-plans.md"
FIGURE = RESULTS / "maze2d-plans.png"
_SNAPSHOT = re.compile(r"teacher-(\d+)\.safetensors$")


def _layout(env_id: str):
    from ctp.envs import maze2d

    return maze2d.MAZES[maze2d.MAZE_OF_TASK[env_id]]


def _write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    _write(path, json.dumps(obj, indent=2))


def _check(models, env_id: str, sampler: str, steps: int, starts: np.ndarray) -> dict:
    from ctp.eval.maze_plans import check_plans
    from ctp.planning.planner import Planner
    from ctp.provenance import provenance

    planner = Planner(models, sampler=sampler, steps=steps, device="cpu")
    return check_plans(planner, _layout(env_id), starts) | {"env": env_id, **provenance()}


def check_run(
    name: str, env_id: str, evals: list[str], starts: np.ndarray, rerun: bool = False
) -> None:
    """Each planner setting of `evals` on run `name`, skipping the checks already written
    (all run again with `rerun`)."""
    from ctp.models import load_run

    models = load_run(CHECKPOINTS / name)
    for evaluation in evals:
        out = OUT / f"{name}-{evaluation}.json"
        if out.is_file() and not rerun:
            continue
        sampler, steps = _split(evaluation)
        r = _check(models, env_id, sampler, steps, starts) | {"run": name}
        _write_json(out, r)
        print(f"{name} {evaluation}: valid {r['chosen_valid']:.2f}", flush=True)


def check_snapshots(name: str, base: str, env_id: str, steps: int, starts: np.ndarray) -> None:
    """Each teacher snapshot of run `name`, with the heads of `name` or else of `base`."""
    from ctp.errors import CTPError
    from ctp.models import load_run
    from ctp.training.checkpoint import load_weights

    run_dir = CHECKPOINTS / name
    heads = run_dir if (run_dir / "critic.safetensors").is_file() else CHECKPOINTS / base
    same = (run_dir / "normalizers.json").read_text() == (heads / "normalizers.json").read_text()
    if not same:
        raise CTPError(f"{heads} was normalised differently from {run_dir}: its heads do not fit")
    models = load_run(heads)
    for snap in sorted((run_dir / "snapshots").glob("teacher-*.safetensors")):
        step = int(_SNAPSHOT.search(snap.name).group(1))
        out = OUT / f"{name}-snapshot{step}-diffusion-{steps}.json"
        if out.is_file():
            continue
        load_weights(snap, models.teacher)
        r = _check(models, env_id, "diffusion", steps, starts)
        _write_json(out, r | {"run": name, "teacher_steps": step, "heads_from": heads.name})
        print(f"{name} teacher {step}: valid {r['chosen_valid']:.2f}", flush=True)


def false_alarms(env_id: str, data_dir: Path, starts: int = 200_000) -> None:
    """The chord check on the dataset's own windows (H = 32, M = 15), first `starts` windows."""
    from ctp.data.loading import load_dataset
    from ctp.envs.registry import get_task
    from ctp.eval.maze_plans import chord_crossings
    from ctp.provenance import provenance

    out, path = OUT / f"{env_id}-dataset-chords.json", data_dir / f"{env_id}.hdf5"
    if out.is_file() or not path.is_file():
        return
    task = get_task(env_id)
    dataset = load_dataset(path, max_episode_steps=task.max_episode_steps)
    obs = np.concatenate([ep.observations for ep in dataset.episodes])
    span = task.stride * (task.horizon - 1)
    rate = chord_crossings(obs[: starts + span], task.stride, task.horizon, _layout(env_id))
    _write_json(out, {"env": env_id, "windows": starts, "crossing": rate, **provenance()})


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def _goal_index(r: dict) -> str:
    index = r["chosen_first_goal_index"]
    return "–" if index is None else f"{index:g}"


def write_report() -> None:
    rows = [json.loads(p.read_text()) for p in sorted(OUT.glob("*.json"))]
    plain = [r for r in rows if "sampler" in r and "teacher_steps" not in r]
    snaps = [r for r in rows if "teacher_steps" in r]
    chords = {r["env"]: r for r in rows if "crossing" in r}
    order = {name: i for i, name in enumerate(PLAN)}
    plain.sort(key=lambda r: (r["run"], order.get(f"{r['sampler']}-{r['steps']}", 99)))
    lines = [
        "# Maze2D plans against the walls (no rollout)",
        "",
        "Written by `python benchmarks/maze2d_plans.py` from the files in `maze2d-plans/` (each",
        "with its command, git commit, machine and date). One decision from each start state",
        "(D4RL's reset draws, the same for every row), 50 candidates each. *Through walls*: a",
        "chord between consecutive plan states (15 environment steps apart) passes through a wall",
        "cell. The *first jump* is the chord from the start to plan state 1, the pair the inverse",
        "dynamics acts on. *Valid*: the critic's chosen plan passes through no wall and comes",
        "within 0.5 of the goal; *first goal index*: the median plan index where it first does.",
        "*Blocked* (checks run since 2026-12-18): a chord comes closer to a wall than the ball's",
        "radius (0.1) and than its start already is, so it also counts the corners a chord clips",
        "with no point inside a wall, which *through walls* misses (`chords_blocked`).",
        "A proxy for plan quality, not a score (docs/choices.md, 'Maze2D plans, checked').",
        "",
        "| run | planner | NFE | starts | states in walls | candidates through walls "
        "| chosen through walls | chosen's first jump through a wall | candidates blocked "
        "| chosen blocked | chosen's first jump blocked | chosen valid | first goal index |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in plain:
        planner = "CTP" if r["sampler"] == "ctm" else "diffusion (Heun)"
        lines.append(
            f"| {r['run']} | {planner} {r['steps']} | {r['nfe_per_decision']} | {r['starts']} "
            f"| {_pct(r['state_in_wall'])} | {_pct(r['plan_crosses_wall'])} "
            f"| {_pct(r['chosen_crosses_wall'])} | {_pct(r['chosen_first_jump_crosses_wall'])} "
            f"| {_pct(r.get('plan_blocked'))} | {_pct(r.get('chosen_blocked'))} "
            f"| {_pct(r.get('chosen_first_jump_blocked'))} "
            f"| {_pct(r['chosen_valid'])} | {_goal_index(r)} |"
        )
    if snaps:
        snaps.sort(key=lambda r: (r["run"], r["teacher_steps"]))
        lines += [
            "",
            "## Teacher budget",
            "",
            "Teacher snapshots of a longer run (`benchmarks/maze2d_scale.py`: the same preset and",
            "data, only the teacher's step count raised), each planned with diffusion (Heun) at",
            "the steps shown; critic and inverse dynamics from the run named.",
            "",
            "| run | teacher steps | planner | candidates through walls | chosen through walls "
            "| chosen's first jump through a wall | chosen valid | heads from |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in snaps:
            lines.append(
                f"| {r['run']} | {r['teacher_steps']} | diffusion {r['steps']} "
                f"| {_pct(r['plan_crosses_wall'])} | {_pct(r['chosen_crosses_wall'])} "
                f"| {_pct(r['chosen_first_jump_crosses_wall'])} | {_pct(r['chosen_valid'])} "
                f"| {r['heads_from']} |"
            )
    if chords:
        lines += ["", "## False alarms of the chord check on the datasets' own windows", ""]
        lines += ["| dataset | windows | through walls |", "|---|---|---|"]
        for env_id, r in sorted(chords.items()):
            lines.append(f"| {env_id} | {r['windows']} | {_pct(r['crossing'])} |")
    commits = sorted({r["git_commit"] for r in rows})
    machines = sorted({r["device"] for r in rows})
    dates = sorted(r["date"][:10] for r in rows)
    if rows:
        lines += [
            "",
            f"Commits: {', '.join(commits)}. Machines: {'; '.join(machines)}. "
            f"Dates: {dates[0]} to {dates[-1]}.",
        ]
    REPORT.write_text("\n".join(lines) + "\n")
    if plain:
        _plot(plain)


def _plot(rows: list[dict]) -> None:
    """Share of valid chosen plans against steps, one panel per maze, both samplers per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({r["env"] for r in rows}, key=list(MAZES.values()).index)
    fig, axes = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 3.6), squeeze=False)
    for ax, env_id in zip(axes[0], envs, strict=True):
        for run in sorted({r["run"] for r in rows if r["env"] == env_id}):
            for sampler, marker, name in (("ctm", "o", "CTP"), ("diffusion", "s", "diffusion")):
                mine = sorted(
                    (r for r in rows if r["run"] == run and r["sampler"] == sampler),
                    key=lambda r: r["steps"],
                )
                if mine:
                    xs = [r["steps"] for r in mine]
                    ys = [100 * r["chosen_valid"] for r in mine]
                    label = f"{name}, {(run.removeprefix(env_id) or '-joined').lstrip('-')}"
                    ax.plot(xs, ys, marker=marker, label=label)
        ax.set_xscale("log")
        ax.set_xticks([1, 2, 5, 10, 20, 40], labels=["1", "2", "5", "10", "20", "40"])
        ax.set_ylim(-5, 105)
        ax.set_title(env_id, fontsize=9)
        ax.set_xlabel("denoising steps (CTM jumps or Heun steps K)")
        ax.set_ylabel("chosen plans valid (%)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mazes", nargs="+", choices=list(MAZES), default=list(MAZES))
    parser.add_argument("--paths", nargs="+", choices=list(RUNS), default=[DEFAULT_PATHS])
    parser.add_argument("--evals", nargs="*", choices=PLAN, default=PLAN)
    parser.add_argument("--starts", type=int, default=60, help="start states per check")
    parser.add_argument("--runs", nargs="+", help="run folder names (instead of --paths)")
    parser.add_argument("--snapshots", help="a benchmarks/maze2d_scale.py run folder name")
    parser.add_argument("--snapshot-steps", type=int, default=20, help="diffusion K")
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    parser.add_argument("--rerun", action="store_true", help="check again what is written")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    if not args.report_only:
        import torch

        from ctp.eval.maze_plans import reset_states

        torch.set_num_threads(1)
        for maze in args.mazes:
            env_id = MAZES[maze]
            starts = reset_states(_layout(env_id), args.starts, seed=0)
            false_alarms(env_id, args.data_dir)
            if args.snapshots:
                base = args.snapshots.split("-teacher")[0]
                check_snapshots(args.snapshots, base, env_id, args.snapshot_steps, starts)
                continue
            names = [run_name(env_id, paths) for paths in args.paths]
            if args.runs:
                names = [name for name in args.runs if name.startswith(env_id)]
            for name in names:
                check_run(name, env_id, args.evals, starts, args.rerun)
    write_report()


if __name__ == "__main__":
    main()
