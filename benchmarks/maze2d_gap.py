"""The distillation gap (ctp.eval.distillation) of Maze2D checkpoint sets, no rollout.

For each run: `--starts` start states drawn as D4RL's reset draws them (the same states for
every run of a maze) x `--candidates` noise draws each, and every planner setting's plans from
that same noise against the teacher's Heun solve with K = `--reference-steps`. One JSON per run
under benchmarks/results/maze2d-gap/, the table in benchmarks/results/maze2d-gap.md.

    python benchmarks/maze2d_gap.py --runs maze2d-umaze-v1-goal_inpainting-teacher10000-id20000-idnoise0.02
    python benchmarks/maze2d_gap.py --report-only
"""

from __future__ import annotations

import argparse
import json

from maze2d import CHECKPOINTS, MAZES, RESULTS, _evaluation, _fmt, _paired, _split, _write

OUT = RESULTS / "maze2d-gap"
REPORT = RESULTS / "maze2d-gap.md"
SETTINGS = ["ctm-1", "ctm-2", "diffusion-1", "diffusion-10", "diffusion-20"]


def measure(name: str, starts: int, candidates: int, reference_steps: int) -> dict:
    from ctp.envs import maze2d
    from ctp.eval.distillation import plan_gaps
    from ctp.eval.maze_plans import reset_states
    from ctp.models import load_run
    from ctp.provenance import provenance

    models = load_run(CHECKPOINTS / name)
    env_id = models.config.env_id
    layout = maze2d.MAZES[maze2d.MAZE_OF_TASK[env_id]]
    states = reset_states(layout, starts, seed=0)
    settings = [_split(s) for s in SETTINGS]
    gaps = plan_gaps(
        models,
        states,
        settings,
        reference=("diffusion", reference_steps),
        candidates=candidates,
    )
    return {
        "run": name,
        "env": env_id,
        "starts": starts,
        "candidates": candidates,
        "reference": f"diffusion-{reference_steps}",
        "gaps": gaps,
        **provenance(),
    }


def source_set(name: str) -> str:
    """The set whose teacher, inverse dynamics and critic a retrained student's set copied
    (`<source>-student<N>[variant]`, maze2d_scale.py), or `name` itself."""
    return name.split("-student")[0]


def _scores(name: str) -> list[str]:
    """CTP 1 step with one candidate on seeds 0-..., and it minus the source set's CTP 1 step
    and diffusion K = 20 (one candidate each, the same episodes)."""
    ctp = _evaluation(name, "ctm-1", "-n1")
    if ctp is None:
        return ["not run"] * 3
    source = source_set(name)
    own = _evaluation(source, "ctm-1", "-n1") if source != name else None
    diffusion = _evaluation(source, "diffusion-20", "-n1")
    return [
        f"{_fmt(ctp['normalized_score'])} (n={ctp['episodes']})",
        _paired(ctp, own) if own is not None else "-",
        _paired(ctp, diffusion) if diffusion is not None else "not run",
    ]


def write_report() -> None:
    rows = [json.loads(p.read_text()) for p in sorted(OUT.glob("*.json"))]
    env_order = list(MAZES.values())
    rows.sort(key=lambda r: (env_order.index(r["env"]), r["run"]))
    head = " | ".join(SETTINGS)
    lines = [
        "# Maze2D distillation gap",
        "",
        "Written by `python benchmarks/maze2d_gap.py`; the method is in `ctp.eval.distillation`.",
        "Each cell: the RMS difference, in normalised state units, between a setting's plans",
        "and the reference's (the teacher's Heun solve) from the same noise x_T, then the mean",
        "distance between their planned positions in maze units. The inpainted first state and",
        "goal are left out. Lower is closer to the teacher's ODE. The scores: CTP 1 step with one",
        "candidate per decision on start seeds 0-149 (`ctp evaluate --candidates 1`), and it",
        "minus the source set's CTP 1 step and diffusion K = 20 (one candidate each), episode by",
        "episode; a set with a retrained student (`-student<N>...`, `benchmarks/maze2d_scale.py`)",
        "shares its source set's teacher, inverse dynamics and critic.",
        "",
        f"| run | reference | starts x candidates | {head} | CTP 1 step, one candidate | minus the"
        " source's CTP 1 step | minus the source's diffusion K=20 | commit |",
        "|---|---|---|" + "---|" * len(SETTINGS) + "---|---|---|---|",
    ]
    for r in rows:
        cells = [
            f"{r['gaps'][s]['gap']:.4f} / {r['gaps'][s]['position_gap']:.3f}" for s in SETTINGS
        ]
        lines.append(
            f"| {r['run']} | {r['reference']} | {r['starts']} x {r['candidates']} | "
            + " | ".join([*cells, *_scores(r["run"])])
            + f" | {r['git_commit'][:7]} |"
        )
    _write(REPORT, "\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", nargs="*", default=[], help="run folder names")
    parser.add_argument("--starts", type=int, default=100)
    parser.add_argument("--candidates", type=int, default=8)
    parser.add_argument("--reference-steps", type=int, default=40, help="the teacher's Heun K")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    if min(args.starts, args.candidates, args.reference_steps) < 1:
        parser.error("--starts, --candidates and --reference-steps must be positive")
    if not args.report_only:
        import torch

        torch.set_num_threads(1)
        for name in args.runs:
            if not (CHECKPOINTS / name / "student.safetensors").is_file():
                parser.error(f"{CHECKPOINTS / name} has no trained student")
        for name in args.runs:
            out = OUT / f"{name}.json"
            if out.is_file():
                continue
            OUT.mkdir(parents=True, exist_ok=True)
            r = measure(name, args.starts, args.candidates, args.reference_steps)
            _write(out, json.dumps(r, indent=2))
            print(f"{name}: ctm-1 gap {r['gaps']['ctm-1']['gap']:.4f}", flush=True)
    write_report()


if __name__ == "__main__":
    main()
