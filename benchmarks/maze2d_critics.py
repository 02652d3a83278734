"""A critic ensemble on top of a finished Maze2D checkpoint set, every other stage copied.

    python benchmarks/maze2d_critics.py --set <SET> --members 5 --pessimism 1

writes benchmarks/checkpoints/<SET>-critics5-pessimism1: SET's teacher, student, inverse
dynamics and normalisers byte for byte, and K critics (`heads.critic_ensemble`) fitted as SET's
one critic was (loss, returns, steps, learning rate, batch), from their own initialisations on
the same batches. The set's planner scores plans by mean_k V_k - beta * std_k V_k
(`planner.critic_pessimism`, ctp.planning.critic). Another --pessimism over the same members
copies the critics of a set that already trained them instead of fitting them again, so the
sets differ in beta alone. Resumable: re-run the same command.

The planner's selection (beta, and the number of candidates N) is chosen on validation
episodes apart from the report's seeds: evaluations written with `ctp evaluate <set> --seed
2000 [--critic-pessimism <beta>] [--candidates <N>] --out
benchmarks/results/maze2d-selection/<source>[-critics<K>]-<evaluation>[-n<N>]-seed<S>[-beta<beta>].json`
(-critics<K> and -beta together), beside the one-critic source's `<source>-<evaluation>-seed<S>.json`
(50 candidates) on the same seeds. `--report-only` tables them in
benchmarks/results/maze2d-selection.md, each paired with that one episode by episode, with
where the episodes outside the goal ended.

    python benchmarks/maze2d_critics.py --report-only
"""

from __future__ import annotations

import argparse
import re
from dataclasses import replace
from pathlib import Path

from maze2d import CHECKPOINTS, RESULTS, _fmt, _paired, _seeds, _write

COPIED = ["teacher.safetensors", "student.safetensors", "inverse_dynamics.safetensors"]
VALIDATION = RESULTS / "maze2d-selection"
REPORT = RESULTS / "maze2d-selection.md"
VALIDATION_NAME = re.compile(
    r"(?P<source>.+?)(?:-critics(?P<members>\d+))?-(?P<evaluation>(?:ctm|diffusion)-\d+)"
    r"(?:-n(?P<candidates>\d+))?(?:-seed(?P<seed>\d+))?(?:-beta(?P<beta>\d+(?:\.\d+)?))?"
)


def ensemble_name(source: str, members: int, pessimism: float) -> str:
    """The run folder of `source` with `members` critics and a planner of this beta."""
    return f"{source}-critics{members}-pessimism{pessimism:g}"


def trained_members(source: str, members: int) -> Path | None:
    """A finished set of `source` with `members` critics and any beta (its critic file), or None."""
    pattern = re.compile(re.escape(f"{source}-critics{members}-pessimism") + r"[\d.]+")
    for path in sorted(CHECKPOINTS.glob(f"{source}-critics{members}-pessimism*")):
        if pattern.fullmatch(path.name) and (path / "critic.safetensors").is_file():
            return path / "critic.safetensors"
    return None


def _short(commit: str) -> str:
    """A commit's first 7 hex digits, keeping a "-dirty" mark."""
    return commit[:7] + ("-dirty" if commit.endswith("-dirty") else "")


def _outside(r: dict) -> str:
    """The episodes that ended outside the goal disc: how many, and the cell most ended in."""
    from maze2d_endings import endings

    e = endings(r)
    out = e["outside_by_cell"]
    if not out:
        return "0"
    top = out[0]
    count = e["left_the_goal"]["episodes"] + e["never_arrived"]["episodes"]
    return f"{count} ({top['episodes']} in cell ({top['cell'][0]}, {top['cell'][1]}))"


def validation_rows() -> list[str]:
    """One table row per evaluation under VALIDATION, paired with the one-critic source's
    evaluation of the same sampler and seeds with 50 candidates when there is one."""
    import json

    found = {}
    for path in sorted(VALIDATION.glob("*.json")):
        m = VALIDATION_NAME.fullmatch(path.stem)
        if m is None or (m["members"] is None) != (m["beta"] is None):
            raise ValueError(f"{path}: not a name maze2d_critics.py reads (see its docstring)")
        found[path] = (m, json.loads(path.read_text()))
    one = {
        (m["source"], m["evaluation"], m["seed"]): r
        for m, r in found.values()
        if m["beta"] is None and m["candidates"] is None
    }

    def order(x):
        m, r = x
        return (m["source"], m["members"] is not None, float(m["beta"] or 0), -r["candidates"])

    rows = []
    for m, r in sorted(found.values(), key=order):
        base = one.get((m["source"], m["evaluation"], m["seed"]))
        paired = "not run" if base is None else "-" if base is r else _paired(r, base)
        critics = "1" if m["members"] is None else f"{m['members']}, beta {m['beta']}"
        rows.append(
            f"| `{m['source']}` | {m['evaluation']} | {r['candidates']} | {critics} | {_seeds(r)} "
            f"| {_fmt(r['normalized_score'])} (n={r['episodes']}) | {paired} | "
            f"{r['success_rate']:.2f} | {_outside(r)} | {_short(r['git_commit'])}, {r['device']}, "
            f"{r['date'][:10]} |"
        )
    return rows


def write_report() -> None:
    rows = validation_rows()
    lines = [
        "# Maze2D: choosing the planner's selection on validation seeds",
        "",
        "Written by `python benchmarks/maze2d_critics.py --report-only` from the evaluations in",
        "`benchmarks/results/maze2d-selection/`, on validation seeds apart from the report's: a",
        "set with K critics planning with the score mean - beta * std (`ctp evaluate",
        "--critic-pessimism beta`), and the one-critic source set with fewer candidates",
        "(`--candidates N`), beside the one-critic set with 50 candidates on the same seeds.",
        "Paired: the score minus that one's, episode by episode (mean ± s.e.). Outside: the",
        "episodes that ended outside the goal disc, and the cell most of them ended in. Each",
        "file holds its command.",
        "",
        "| source set | evaluation | candidates | critics | seeds | normalized score | paired with one critic, 50 candidates | success | outside | commit, machine, date |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    _write(REPORT, "\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--report-only", action="store_true", help="write the selection table")
    parser.add_argument("--set", help="a finished set under benchmarks/checkpoints/")
    parser.add_argument("--members", type=int, default=5, help="critics K (at least 2)")
    parser.add_argument(
        "--pessimism", type=float, default=1.0, help="beta of the planner's score (>= 0)"
    )
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    args = parser.parse_args()
    if args.report_only:
        write_report()
        print(f"wrote {REPORT}")
        return
    if args.set is None:
        parser.error("--set is required unless --report-only")
    if args.members < 2:
        parser.error(f"--members {args.members} must be at least 2")
    if not 0.0 <= args.pessimism < float("inf"):
        parser.error(f"--pessimism {args.pessimism:g} must be finite and at least 0")

    from ctp.models import read_run_config
    from ctp.training.train import train

    source = CHECKPOINTS / args.set
    missing = [f for f in (*COPIED, "normalizers.json") if not (source / f).is_file()]
    if not (source / "config.json").is_file() or missing:
        parser.error(f"--set: {source} is not a finished set (no {', '.join(missing) or 'config'})")
    cfg, _ = read_run_config(source)
    if cfg.heads.critic_ensemble != 1:
        parser.error(f"--set: {source} already has {cfg.heads.critic_ensemble} critics")
    cfg = replace(
        cfg,
        heads=replace(cfg.heads, critic_ensemble=args.members),
        planner=replace(cfg.planner, critic_pessimism=args.pessimism),
    )
    dataset = args.data_dir / f"{cfg.env_id}.hdf5"
    if not dataset.is_file():
        parser.error(f"{dataset} does not exist: generate it (benchmarks/maze2d.py does)")
    from maze2d_scale import _copy_missing

    run_dir = CHECKPOINTS / ensemble_name(args.set, args.members, args.pessimism)
    run_dir.mkdir(parents=True, exist_ok=True)
    _copy_missing(source, run_dir, [*COPIED, "normalizers.json"])
    critics = trained_members(args.set, args.members)
    if critics is not None and critics.parent != run_dir:
        _copy_missing(critics.parent, run_dir, ["critic.safetensors"])
    train(cfg, dataset, run_dir, stages=["critic"])
    print(f"{run_dir.name}: trained", flush=True)


if __name__ == "__main__":
    main()
