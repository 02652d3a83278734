"""The Maze2D benchmark: the paper's Maze2D table and speed/quality figure, side by side with the
diffusion baseline on the same checkpoints.

For each maze: regenerate the dataset at the paper's size, train the four models (resumable),
evaluate CTP with 1 and 2 steps and the diffusion baseline with K = 1, 2, 5, 10, 20, 40 Heun
steps, time one decision of each (1 environment x 50 candidates), and write
benchmarks/results/maze2d.json, maze2d.md and the two figures. Each evaluation and each latency
race is its own file under benchmarks/results/maze2d/, and the report is rebuilt from those files:
every step skips what is already there and an evaluation a stop left unfinished goes on from
its saved episodes (`ctp evaluate --resume`), so the command can be re-run (also across
sessions) until everything is, and processes that run different mazes or `--evals` side by
side do not overwrite each other's results. `--paths` picks the set of checkpoints (docs/choices.md), each
with its own file-name suffix and row label: `goal_inpainting` (the presets' default, suffix
`-goal_inpainting`) trains on the per-target episodes of the data (each ends where the controller
stops at its target and is repeat-padded from there) with each window's last state inpainted,
and plans with the maze's goal (zero velocity) inpainted at plan index H - 1, after Diffuser's
Maze2D convention; `joined` (no suffix; the default before that set was measured) trains on the
data joined into one trajectory and plans with the first state fixed only; `goal_arrivals`
trains on DV's goal-arrival paths, and `goal_arrivals_id_episodes` also trains the inverse
dynamics on the uncut episodes. Each maze's checkpoints are the committed set trained with
today's settings where there is one (found by its config.json), else its folder for `--paths`.
An evaluation re-run from other start seeds (`--seed N`, written to
`<run>-<evaluation>-seed<N>.json`: the same checkpoints on episodes that no setting was picked
on) or in bf16 (`ctp evaluate --precision bf16`, `<run>-<evaluation>-bf16.json`) is reported
beside the first, and so is a latency race run on another machine (`--race-only --latency-tag
TAG`: the committed sets raced alone, no data or training, to `<run>-latency-<TAG>.json`).

    python benchmarks/maze2d.py --mazes umaze --preset cpu
    python benchmarks/maze2d.py --mazes medium --paths goal_arrivals --evals ctm-1
    python benchmarks/maze2d.py --mazes medium --paths joined --evals ctm-1 ctm-2
    python benchmarks/maze2d.py --mazes large --evals ctm-1 --seed 1000 --no-latency
    python benchmarks/maze2d.py --race-only --latency-tag amd-epyc --latency-rounds 20
    python benchmarks/maze2d.py --report-only
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import itertools
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"
CHECKPOINTS = ROOT / "checkpoints"
MAZES = {"umaze": "maze2d-umaze-v1", "medium": "maze2d-medium-v1", "large": "maze2d-large-v1"}
PAPER = {  # The CTP paper, Maze2D table (references, never outputs).
    "maze2d-umaze-v1": {"CTP": (154.1, 2.3), "Diffuser": (113.9, 3.1), "RACTD": (125.7, 0.6)},
    "maze2d-medium-v1": {"CTP": (167.1, 2.4), "Diffuser": (121.5, 2.7), "RACTD": (130.8, 1.8)},
    "maze2d-large-v1": {"CTP": (216.7, 3.4), "Diffuser": (123.0, 6.4), "RACTD": (143.8, 0.0)},
}
PLAN = ["ctm-1", "ctm-2"] + [f"diffusion-{k}" for k in (1, 2, 5, 10, 20, 40)]
OUT = RESULTS / "maze2d"  # one JSON per evaluation and per latency race; the report reads them
# A run with a longer teacher, and maybe another inverse dynamics (maze2d_scale.py):
# -teacher<T>[-id<I>][-rel<R>][-tgt<P>][-idnoise<S>][-idseed<Z>][-student<N>[variant]][-absorbing]
# [-critic<C>][-expectile<tau>][-critics<K>-pessimism<beta>], where a student's variant is
# maze2d_scale.student_suffix's: other CTM settings; -critic and -expectile are
# maze2d_scale.critic_suffix's (a critic refitted on that set), the last maze2d_critics.py's (K
# critics in place of the one, plans scored by mean - beta * std).
STUDENT_VARIANT = (
    r"((?:-nogan|-gan\d+)?(?:-lr[\d.e+-]+?)?(?:-inner(?:online|ema))?(?:-dsm[\d.e+-]+?)?"
    r"(?:-mu[\d.e+-]+?)?(?:-adaptivedsm)?)"
)
ID_SUFFIX = (
    r"(?:-id(\d+))?(?:-rel(\d+))?(?:-tgt(\d+))?(?:-idnoise(\d+(?:\.\d+)?))?(?:-idseed(\d+))?"
    r"(?:-student(\d+)" + STUDENT_VARIANT + r")?(?:-(absorbing))?"
    r"(?:-critic(\d+))?(?:-expectile(\d+(?:\.\d+)?))?"
    r"(?:-critics(\d+)-pessimism(\d+(?:\.\d+)?))?"
)
# The words of a student variant's tokens in a row label.
VARIANT_WORDS = {
    "nogan": "no GAN",
    "gan": "GAN from step ",
    "lr": "lr ",
    "inner": "target inner jump ",
    "dsm": "lambda_DSM ",
    "mu": "target EMA ",
    "adaptivedsm": "adaptive lambda_DSM",
}
TEACHER_SUFFIX = re.compile(r"-teacher(\d+)" + ID_SUFFIX + "$")
# Training data of a set of checkpoints -> (run-name suffix, label, DataConfig fields); `paths`
# goes through `with_paths`, which also sets what that choice implies. The first is the
# presets' default (docs/choices.md); the others are the alternatives measured against it.
RUNS = {
    "goal_inpainting": (
        "-goal_inpainting",
        ", per-target episodes, goal inpainted at H-1",
        {"paths": "episodes", "join_timeouts": False, "goal_inpainting": True},
    ),
    "joined": (
        "",
        ", joined trajectory",
        {
            "paths": "episodes",
            "join_timeouts": True,
            "goal_inpainting": False,
            "absorbing_end": False,
        },
    ),
    "goal_arrivals": ("-goal_arrivals", ", goal-arrival paths", {"paths": "goal_arrivals"}),
    "goal_arrivals_id_episodes": (
        "-goal_arrivals-id_episodes",
        ", goal-arrival paths, inverse dynamics on episodes",
        {"paths": "goal_arrivals", "inverse_dynamics_data": "episodes"},
    ),
}


DEFAULT_PATHS = next(iter(RUNS))


def run_name(env_id: str, paths: str) -> str:
    """The checkpoint folder and result-file prefix of one maze trained on one kind of data."""
    return env_id + RUNS[paths][0]


def run_config(preset_name: str, env_id: str, paths: str):
    """The preset with the training data of `paths` (a key of RUNS)."""
    from dataclasses import replace

    from ctp.config import preset, with_paths

    fields = dict(RUNS[paths][2])
    cfg = with_paths(preset(preset_name, env_id), fields.pop("paths"))
    return replace(cfg, data=replace(cfg.data, **fields))


def _env(name: str) -> str:
    return next(e for e in MAZES.values() if name.startswith(e))


def _label(name: str) -> str:
    """The row label of a run: its maze and training data, and a longer teacher's step count
    (`-teacher<steps>`, benchmarks/maze2d_scale.py)."""
    longer = TEACHER_SUFFIX.search(name)
    base = name[: longer.start()] if longer else name
    suffix = base.removeprefix(_env(base))
    label = _env(base) + next(label for s, label, *_ in RUNS.values() if s == suffix)
    if longer is None:
        return label
    label += f", teacher {int(longer.group(1)):,} steps"
    if longer[2]:
        label += f", inverse dynamics {int(longer.group(2)):,} steps"
    if longer[3]:
        label += f" on its first {longer[3]} dims (x, y) relative to s_k"
    if longer[4]:
        label += f", reading s_(k+M)'s first {longer[4]} dims"
    if longer[5]:
        label += f", trained with noise {longer[5]} on s_(k+M)"
    if longer[6]:
        label += f", inverse-dynamics training seed {longer[6]}"
    if longer[7]:
        label += f", student {int(longer[7]):,} steps"
    if longer[8]:
        label += f" ({_variant_words(longer[8])})"
    if longer[9]:
        label += ", critic on returns with an absorbing end"
    if longer[10]:
        label += f", critic {int(longer[10]):,} steps"
    if longer[11]:
        label += f", critic expectile {longer[11]}"
    if longer[12]:
        label += f", {longer[12]} critics, plans scored by mean - {longer[13]} x std"
    return label


def _variant_words(variant: str) -> str:
    """'-dsm0.1-adaptivedsm' -> 'lambda_DSM 0.1, adaptive lambda_DSM'."""
    words = []
    for key, value in re.findall(r"-([a-z]+)([\d.e+-]*?)(?=-[a-z]|$)", variant):
        if key.startswith("inner"):
            key, value = "inner", key.removeprefix("inner")
        words.append(VARIANT_WORDS[key] + value)
    return ", ".join(words)


def _split(name: str) -> tuple[str, int]:
    sampler, steps = name.rsplit("-", 1)
    return sampler, int(steps)


def _episodes(name: str, args) -> int:
    """Episodes for one evaluation: the expensive diffusion settings get fewer."""
    sampler, steps = _split(name)
    if sampler == "diffusion" and steps >= args.expensive_from:
        return args.expensive_episodes
    return args.episodes


def checked_maze_runs(parser, args, checkpoints: Path) -> str:
    """The env id of `--maze` for a script that measures `--runs` of one maze, after refusing
    (parser.error) a missing maze, a run of another maze or a run folder that is not trained."""
    if args.maze is None:
        parser.error("--maze is required unless --report-only")
    env_id = MAZES[args.maze]
    bad = [r for r in args.runs if not r.startswith(env_id)]
    if bad:
        parser.error(f"run {bad[0]} is not a {env_id} run")
    missing = [r for r in args.runs if not (checkpoints / r / "config.json").is_file()]
    if missing:
        parser.error(f"{checkpoints / missing[0]} is not a trained run folder")
    return env_id


def maze_runs_parser(
    description: str, starts: int | None, steps: int | None
) -> argparse.ArgumentParser:
    """The command line of a script that measures `--runs` of one `--maze` (maze2d_hold.py,
    maze2d_tracking.py, maze2d_starts.py): --maze, --runs, --report-only, and --starts and
    --steps with these defaults where they are given."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--maze", choices=list(MAZES))
    parser.add_argument(
        "--runs", nargs="+", default=[], help="run folders in benchmarks/checkpoints"
    )
    for flag, default in (("--starts", starts), ("--steps", steps)):
        if default is not None:
            parser.add_argument(flag, type=int, default=default)
    parser.add_argument("--report-only", action="store_true")
    return parser


def maze_sections(out: Path, head, columns: list[str], rows) -> list[str]:
    """A report section per maze JSON under `out`: the maze, `head(r)` with the command, commit,
    machine and date that wrote it, and a table of `columns`, a row per cell list of `rows(r)`."""
    lines = []
    for path in sorted(out.glob("*.json")):
        r = json.loads(path.read_text())
        lines += [
            f"## {r['env']}",
            "",
            f"{head(r)}; `{r['command']}` at {r['git_commit'][:7]}, {r['device']}, "
            f"{r['date'][:10]}.",
            "",
            "| " + " | ".join(columns) + " |",
            "|" + "---|" * len(columns),
            *("| " + " | ".join(cells) + " |" for cells in rows(r)),
            "",
        ]
    return lines


def _write(path: Path, text: str) -> None:
    """Write through a temporary file, so that a reader (another benchmark process) never sees
    half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def run_maze(env_id: str, args) -> None:
    from ctp.datagen.maze2d import generate_maze2d
    from ctp.eval.workflow import evaluate_run
    from ctp.training.train import train

    dataset = args.data_dir / f"{env_id}.hdf5"
    if not dataset.is_file():
        generate_maze2d(env_id, dataset, seed=0, progress=True)
    cfg = run_config(args.preset, env_id, args.paths)
    # The committed set trained this way if there is one (its stages are done: train() checks
    # its config and skips them), else the maze's folder for these paths.
    name = trained_set(cfg, env_id, args.paths) or run_name(env_id, args.paths)
    run_dir = CHECKPOINTS / name
    train(cfg, dataset, run_dir, progress=True)
    OUT.mkdir(parents=True, exist_ok=True)
    race = race_path(name, args.latency_tag)
    if args.latency and (args.rerun_latency or not race.is_file()):
        _write(race, json.dumps(latency_race(env_id, run_dir, args), indent=2))
    write_report()
    for evaluation in args.evals:
        sampler, steps = _split(evaluation)
        out = OUT / f"{name}-{evaluation}{f'-seed{args.seed}' if args.seed else ''}.json"
        if out.is_file():
            continue
        r, _, png = evaluate_run(
            run_dir,
            episodes=_episodes(evaluation, args),
            sampler=sampler,
            steps=steps,
            num_envs=args.envs,
            seed=args.seed,
            device=args.device,
            out=out,
            plot=True,
            resume=True,
        )
        if png is not None and evaluation == "ctm-1" and not args.seed:
            shutil.copy(png, RESULTS / f"{name}-ctp-1.png")
        write_report()
        print(f"{name} {evaluation}: {r['normalized_score']}", flush=True)


def race_set(env_id: str, args) -> None:
    """`--race-only`: the latency race of the committed set trained as `args` would train it,
    written to `race_path(set, --latency-tag)` (an existing race is kept unless --rerun-latency)."""
    cfg = run_config(args.preset, env_id, args.paths)
    name = trained_set(cfg, env_id, args.paths)
    if name is None:
        raise SystemExit(
            f"{env_id}: no committed set in {CHECKPOINTS} trains as --preset {args.preset}"
        )
    race = race_path(name, args.latency_tag)
    if args.rerun_latency or not race.is_file():
        _write(race, json.dumps(latency_race(env_id, CHECKPOINTS / name, args), indent=2))


def race_path(name: str, tag: str = "") -> Path:
    """results/maze2d/<name>-latency.json, or <name>-latency-<tag>.json: the race of another
    machine, kept beside the first (`--latency-tag`)."""
    if tag and not re.fullmatch(r"[a-z0-9]+(-[a-z0-9]+)*", tag):
        raise SystemExit(f"--latency-tag {tag!r}: use lower-case letters, digits and dashes")
    return OUT / f"{name}-latency{f'-{tag}' if tag else ''}.json"


def _races(name: str) -> list[dict]:
    """`name`'s latency races: the untagged one first, then the tagged ones by tag."""
    tagged = sorted(OUT.glob(f"{name}-latency-*.json"))
    paths = [p for p in [race_path(name), *tagged] if p.is_file()]
    return [json.loads(p.read_text()) for p in paths]


def latency_race(env_id: str, run_dir: Path, args) -> dict:
    """One decision, 1 environment x 50 candidates: CTP (1, 2 steps) vs diffusion (every K),
    timed in interleaved rounds (`race_latencies`), with --latency-threads torch threads (the
    provenance's device names how many); with --latency-bf16 the same again under bf16
    autocast, in the same run (key "bf16"), with --latency-compile in fp32 with every
    denoiser under torch.compile (key "compiled"), with --latency-two-threads in fp32 on two
    torch threads, the issue's "2 CPU cores" (key "two_threads"), with
    --latency-compile-two-threads both at once (key "compiled_two_threads"), and with
    --latency-two-workers in fp32 on one torch thread each of two planner workers, the
    candidates split between them (key "two_workers")."""
    from ctp.eval.latency import component_costs, race_latencies, round_ratios
    from ctp.models import load_run
    from ctp.planning.planner import Planner
    from ctp.provenance import provenance

    threads = torch.get_num_threads()
    torch.set_num_threads(args.latency_threads or threads)
    try:
        models = load_run(run_dir, device=args.device)
        # (1, obs_dim); a goal-inpainted run's planner inpaints the maze's goal itself
        obs = _make(env_id).reset(seed=0)[0][None].astype(np.float32)

        def race(
            amp: bool, compile: bool = False, num_threads: int | None = None, workers: int = 1
        ) -> dict:
            if num_threads is not None:
                torch.set_num_threads(num_threads)

            def planner(sampler: str, steps: int) -> Planner:
                return Planner(
                    models,
                    sampler=sampler,
                    steps=steps,
                    candidates=50,
                    device=args.device,
                    amp=amp,
                    compile=compile,
                    workers=workers,
                )

            planners = {name: planner(*_split(name)) for name in PLAN}
            # Interleaved rounds: every planner sees the same drift of the host. The warm-up
            # calls also run the compiler when `compile` is on (one shape: it compiles once).
            rows = race_latencies(planners, obs, warmup=2, repeats=args.latency_rounds)
            ctp = planners["ctm-1"]
            kind = torch.device(args.device).type
            with torch.autocast(kind, dtype=torch.bfloat16, enabled=amp):
                c = component_costs(ctp, 1)["c"]
            return {
                "latency_ms": rows,
                "threads": torch.get_num_threads(),
                "workers": workers,
                "c": c,
                "ratio_20_over_1": rows["diffusion-20"]["median_ms"] / rows["ctm-1"]["median_ms"],
                "ratio_rounds": round_ratios(rows, "diffusion-20", "ctm-1"),
                "ratio_ceiling": (39 + c) / (1 + c),
            }

        measured = {"env": env_id, **race(amp=False)}
        if args.latency_bf16:
            measured["bf16"] = race(amp=True)
        if args.latency_compile:
            measured["compiled"] = race(amp=False, compile=True)
        provenance_ = provenance(args.device)  # its device names the threads of the first race
        if args.latency_two_threads:
            measured["two_threads"] = race(amp=False, num_threads=2)
        if args.latency_compile_two_threads:
            measured["compiled_two_threads"] = race(amp=False, compile=True, num_threads=2)
        if args.latency_two_workers:
            measured["two_workers"] = race(amp=False, num_threads=1, workers=2)
        return measured | provenance_
    finally:
        torch.set_num_threads(threads)


def _make(env_id: str):
    from ctp.envs.registry import make_env

    return make_env(env_id)


def _fmt(score: dict) -> str:
    return f"{score['mean']:.1f} ± {score['stderr']:.1f}"


def _cell(by: dict, key, score: str = "normalized_score") -> str:
    """The score of by[key] with its episode count, or why there is none."""
    if key not in by:
        return "not run"
    if score not in by[key]:
        return "not recorded"
    return _fmt(by[key][score]) + f" (n={by[key]['episodes']})"


def _budgets(name: str) -> tuple:
    """(teacher steps, inverse-dynamics steps, relative dims, target dims, noise, inverse-dynamics
    seed, student steps, student variant, absorbing end 0/1, critic steps, critic expectile,
    critics, pessimism; 0 or "" where not given) of a run with a longer teacher: a total order
    of such runs."""
    m = TEACHER_SUFFIX.search(name)
    return (
        int(m[1]),
        int(m[2] or 0),
        int(m[3] or 0),
        int(m[4] or 0),
        float(m[5] or 0),
        int(m[6] or 0),
        int(m[7] or 0),
        m[8] or "",
        int(bool(m[9])),
        int(m[10] or 0),
        float(m[11] or 0),
        int(m[12] or 0),
        float(m[13] or 0),
    )


def trained_set(want, env_id: str, paths: str) -> str | None:
    """The committed checkpoint set of `env_id` on `paths` (its own folder or one retrained by
    maze2d_scale.py) whose config.json is `want` in every field but the device, as a resumed
    run must be; None if there is none."""
    from ctp.config import RunConfig

    base = run_name(env_id, paths)
    longer = re.compile(re.escape(base) + TEACHER_SUFFIX.pattern)
    for path in sorted(CHECKPOINTS.glob(f"{base}*/config.json")):
        name = path.parent.name
        if name != base and not longer.fullmatch(name):
            continue  # a set of other paths whose name starts the same
        config = json.loads(path.read_text())["config"]
        if RunConfig.from_json(json.dumps(config)).trains_as(want):
            return name
    return None


def preset_sets() -> dict[str, str]:
    """{env_id: run name} of the committed checkpoint sets trained as this script trains today
    (the `cpu` preset on the default paths): the report's headline rows. A maze without such
    a set is left out."""
    found = {}
    for env_id in MAZES.values():
        name = trained_set(run_config("cpu", env_id, DEFAULT_PATHS), env_id, DEFAULT_PATHS)
        if name is not None:
            found[env_id] = name
    return found


def collect() -> tuple[dict, dict]:
    """Every evaluation and latency race on disk, keyed by run name (`run_name`):
    ({run: [results in PLAN order]}, {run: [races in `_races` order]})."""
    evaluations, races = {}, {}
    for paths in RUNS:
        for env_id in MAZES.values():
            base = run_name(env_id, paths)
            pattern = re.compile(
                re.escape(base) + r"-teacher\d+" + ID_SUFFIX + "(?=-(ctm|diffusion|latency))"
            )
            longer = {
                m.group(0) for p in OUT.glob(f"{base}-teacher*") if (m := pattern.match(p.name))
            }
            for name in [base, *sorted(longer, key=_budgets)]:
                rows = _first_evaluations(name)
                if rows:
                    evaluations[name] = rows
                if found := _races(name):
                    races[name] = found
    return evaluations, races


SHARED_STAGES = ["teacher.safetensors", "critic.safetensors", "inverse_dynamics.safetensors"]


def teacher_source(name: str, one_candidate: bool = False) -> str | None:
    """The set a retrained student's set (`<source>-student<N>...`, maze2d_scale.py) copied its
    teacher, critic, inverse dynamics and normalisers from, when all four are byte-identical on
    disk: a diffusion evaluation, which reads no student, is then the same computation on both
    and the source's stands for it; failing that, a set of the same source and critic variant
    but another student whose four files are (`maze2d_scale.py --critic-from`). With
    `one_candidate` (a decision of one candidate never consults the critic) the critic may
    differ, so a set whose critic alone was refitted (`critic_source`) has its source too.
    None otherwise."""
    source = name.split("-student")[0]
    if one_candidate:
        source = CRITIC_VARIANT.sub("", source)
    if source == name:
        return None
    stages = [f for f in SHARED_STAGES if not (one_candidate and f == "critic.safetensors")]
    for candidate in (source, *_student_siblings(name)):
        if _same_files(name, candidate, stages, one_candidate):
            return candidate
    return None


def _student_siblings(name: str) -> list[str]:
    """The checkpoint sets with `name`'s source and critic variant (`CRITIC_VARIANT`) but
    another student (`-student<N>...`), in name order."""
    if "-student" not in name or not CHECKPOINTS.is_dir():
        return []
    head, critic = name.split("-student")[0] + "-student", CRITIC_VARIANT.search(name)[0]
    return sorted(
        p.name
        for p in CHECKPOINTS.iterdir()
        if p.name != name and p.name.startswith(head) and CRITIC_VARIANT.search(p.name)[0] == critic
    )


def one_candidate_source(name: str) -> str | None:
    """The set whose one-candidate CTP evaluations are the same computation as `name`'s: the
    source of a refitted critic (`critic_source`) when its teacher, student and inverse dynamics
    are byte-identical to `name`'s, and so are its normalisers but for the return range, which
    only the critic reads (a decision of one candidate never consults the critic). None
    otherwise."""
    source = critic_source(name)
    stages = ["teacher.safetensors", "student.safetensors", "inverse_dynamics.safetensors"]
    if source is None or not _same_files(name, source, stages, critic_free=True):
        return None
    return source


def _same_files(name: str, source: str, stages: list[str], critic_free: bool) -> bool:
    """Whether `stages` and the normalisers are byte-identical in both sets; with
    `critic_free`, the normalisers but for the critic's return range."""
    for file in stages:
        mine = _file_digest(CHECKPOINTS / name / file)
        if mine is None or mine != _file_digest(CHECKPOINTS / source / file):
            return False
    if not critic_free:
        mine = _file_digest(CHECKPOINTS / name / "normalizers.json")
        return mine is not None and mine == _file_digest(CHECKPOINTS / source / "normalizers.json")
    mine, theirs = (_planning_normalizers(CHECKPOINTS / n) for n in (name, source))
    return mine is not None and mine == theirs


def _planning_normalizers(run_dir: Path) -> dict | None:
    """normalizers.json less the return range (return_min, return_max) that scales the critic's
    targets; None if there is no such file."""
    path = run_dir / "normalizers.json"
    if not path.is_file():
        return None
    stats = json.loads(path.read_text())
    return {k: v for k, v in stats.items() if not k.startswith("return_")}


def _file_digest(path: Path) -> bytes | None:
    """SHA-256 of a file's bytes (None if there is no such file), read once per version of the
    file: the report asks about the same checkpoint files hundreds of times."""
    if not path.is_file():
        return None
    st = path.stat()
    return _digest(path, (st.st_ino, st.st_size, st.st_mtime_ns))


@functools.cache
def _digest(path: Path, version: tuple[int, int, int]) -> bytes:
    return hashlib.sha256(path.read_bytes()).digest()


def _evaluation(name: str, evaluation: str, tail: str = "") -> dict | None:
    """results/maze2d/<name>-<evaluation><tail>.json; for a diffusion evaluation not run on
    `name`, its teacher source's (`teacher_source`; one candidate when `tail` says -n1), and
    for a one-candidate CTP evaluation its critic source's (`one_candidate_source`), marked
    `borrowed_from`."""
    path = OUT / f"{name}-{evaluation}{tail}.json"
    if path.is_file():
        return json.loads(path.read_text())
    one = re.match(r"-n1(?:-|$)", tail) is not None
    if evaluation.startswith("diffusion"):
        source = teacher_source(name, one)
    else:
        source = one_candidate_source(name) if one else None
    if source is None or not (OUT / f"{source}-{evaluation}{tail}.json").is_file():
        return None
    return json.loads((OUT / f"{source}-{evaluation}{tail}.json").read_text()) | {
        "borrowed_from": source
    }


def write_report() -> None:
    """maze2d.json, maze2d.md and the two figures, from every result file under results/maze2d."""
    all_results, races = collect()
    headline = preset_sets()
    _write(
        RESULTS / "maze2d.json",
        json.dumps(
            {
                "evaluations": all_results,
                "reruns": {n: rows for n in all_results if (rows := _reruns(n))},
                "candidates": {n: rows for n in all_results if (rows := _candidate_runs(n))},
                "latency": races,
            },
            indent=2,
        ),
    )
    lines = [
        "# Maze2D benchmark",
        "",
        "Measured by `python benchmarks/maze2d.py` (see the provenance of every row in",
        "`maze2d.json`: command, git commit, machine, date). The paper's numbers are references,",
        "copied from its Maze2D table, in their own columns; they are not outputs of this code.",
        "",
        "## The `cpu` preset as it trains today",
        "",
        "The committed set of each maze whose training config is, in every field but the device,",
        "the one this script trains now (`cpu` preset, per-target episodes, goal inpainted);",
        "every other set is in the next table.",
        "",
        *_headline(all_results, headline),
        "",
        "## Every checkpoint set",
        "",
        "| maze | CTP 1 step (ours) | CTP 2 steps (ours) | diffusion K=20 (ours) | CTP 1 step, DV accounting (ours) | paper CTP | paper Diffuser | paper RACTD |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, results in all_results.items():
        by = {(r["sampler"], r["steps"]): r for r in results}
        p = PAPER[_env(name)]
        lines.append(
            f"| {_label(name)} | {_cell(by, ('ctm', 1))} | {_cell(by, ('ctm', 2))} | {_cell(by, ('diffusion', 20))} | "
            f"{_cell(by, ('ctm', 1), 'normalized_score_latched')} | {p['CTP'][0]} ± {p['CTP'][1]} | {p['Diffuser'][0]} ± {p['Diffuser'][1]} | "
            f"{p['RACTD'][0]} ± {p['RACTD'][1]} |"
        )
    lines += [
        "",
        "Our scores are D4RL's (the sum of the sparse rewards: only steps within 0.5 of the goal",
        'count), as Diffuser\'s are. "DV accounting" scores the same episodes by counting every',
        "step from the first goal hit on (the convention of DV's evaluation code); the paper does",
        "not say which one its table uses. A planner that reaches the goal and then drifts off it",
        'scores low on the first and high on the second. Rows marked "goal-arrival paths" are',
        "checkpoints trained on DV's Maze2D paths, which end where the agent arrives at the goal,",
        'with the critic fitted to -(steps to the goal) (docs/choices.md). Rows marked "goal',
        'inpainted" are trained on the per-target episodes of the data (each ends where the',
        "controller stops at its target and is repeat-padded from there) with every window's last",
        "state inpainted, and plan with the maze's goal (zero velocity) inpainted at H - 1: the",
        "`cpu` preset's default planner, measured better than the others. The others are",
        "trained on the dataset as one continuous trajectory. Except for the goal-arrival rows",
        "the critic is fitted to the discounted sum of the sparse rewards. The joined-trajectory",
        "checkpoints have the first latency races (each planner timed in turn) and 10-minute",
        "timing runs; the headline sets have their own, timed in interleaved rounds, in fp32,",
        "under bf16 autocast and with the denoisers compiled. A goal-inpainted plan has the goal",
        "written into it beside the first state, which adds no network work.",
        'A row naming "teacher N steps" is that set retrained with only the teacher\'s step count',
        'changed (`benchmarks/maze2d_scale.py`); "inverse dynamics ..." after it means only the',
        "inverse dynamics was retrained on top of it, as the label says (steps, inputs, noise on",
        'its training targets; docs/choices.md, "Maze2D inverse dynamics, measured"); a set with',
        "teacher 10,000 steps shares the preset's own set's teacher, student and critic. A",
        '"student N steps" at the end means only the student was distilled again, for N steps,',
        "on top of the set the rest of the label names (its teacher, inverse dynamics and critic);",
        '"critic ..." after that means only the critic was fitted again on top of it.',
        "`maze2d-plans.md` checks the plans of these checkpoints against the maze's walls without",
        "a rollout, for every sampler setting.",
    ]
    lines += _candidates_table(all_results)
    lines += _critic_table(all_results)
    lines += _one_candidate_table(all_results)
    lines += ["", "## Training: the committed checkpoints against the paper's settings", ""]
    lines += _training_table(list(all_results))
    lines += ["", "## Every evaluation", ""]
    lines += [
        'A row marked "its teacher source\'s run" is a diffusion evaluation of the set whose',
        "teacher, critic, inverse dynamics and normalisers a retrained student's set copied, byte",
        "for byte (checked on every report): diffusion planning reads no student, so it is the",
        "same computation on both sets.",
        "",
    ]
    lines += [
        "| maze | sampler | steps | NFE | precision | episodes | seeds | normalized score | DV accounting | success | first arrival | stays | decision ms (E envs x processes) | wall min | commit | machine | date |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    commands = []
    for name, results in all_results.items():
        for r in [*results, *_timing_runs(name), *_reruns(name), *_candidate_runs(name)]:
            latched = (
                _fmt(r["normalized_score_latched"]) if "normalized_score_latched" in r else "-"
            )
            fewer = f", N = {r['candidates']}" if r.get("candidates", 50) != 50 else ""
            if "borrowed_from" in r:
                fewer += " (its teacher source's run)"
            lines.append(
                f"| {_label(name)} | {r['sampler']}{fewer} | {r['steps']} | {r['nfe_per_decision']} | "
                f"{r.get('precision', 'fp32')} | "
                f"{r['episodes']} | {_seeds(r)} | {_fmt(r['normalized_score'])} | {latched} | "
                f"{r['success_rate']:.2f} | {_arrival(r)} | "
                f"{r['latency_ms']['median']:.1f} ({r['num_envs']} x {r.get('processes', 1)}) | "
                f"{r['wall_seconds'] / 60:.1f} | {r['git_commit'][:7]} | {r['device']} | "
                f"{r['date'][:10]} |"
            )
            commands.append(
                f"- {_label(name)}, {r['sampler']} {r['steps']}{fewer}, {r.get('precision', 'fp32')}, "
                f"seeds {_seeds(r)}: `{r['command']}`"
            )
    lines += [
        "",
        "The normalized score is D4RL's: the sum of the sparse rewards over the whole episode, so",
        "only steps spent within 0.5 of the goal count (Diffuser's accounting). DV accounting",
        "counts every step from the first goal hit on, whether the agent stays or not; it is",
        "computed from the same episodes, for comparison with papers that score that way.",
        '"First arrival" is the median step of the first goal hit over the episodes that hit it;',
        '"stays" is the share of the steps after each first hit that are spent at the goal.',
        "",
        "The command of each row, in the same order:",
        "",
        *commands,
    ]
    lines += _unfinished()
    lines += ["", "## Latency, 1 environment x 50 candidates", ""]
    for name, race in _each_race(races):
        for precision, r in _precisions(race):
            lat = r["latency_ms"]
            lines.append(
                f"- {_label(name)}, {precision}: CTP-1 {lat['ctm-1']['median_ms']:.1f} ms, "
                f"diffusion-20 {lat['diffusion-20']['median_ms']:.1f} ms, ratio "
                f"{r['ratio_20_over_1']:.1f}x{_ratio_spread(r)} (ceiling (39 + c) / (1 + c) = "
                f"{r['ratio_ceiling']:.1f}x with c = {r['c']:.3f}); {_machine(race)}, commit "
                f"{race['git_commit'][:7]}, {race['date']}: `{race['command']}`"
            )
    lines += ["", "## Targets", "", "At the `cpu` preset as it trains today:", ""]
    # The 10-minute target times the benchmark's own U-Maze set: the joined one before, now this.
    timed = {"maze2d-umaze-v1", headline.get("maze2d-umaze-v1")}
    lines += _targets(
        {n: all_results[n] for n in headline.values() if n in all_results},
        {n: races[n] for n in headline.values() if n in races},
        timed,
    )
    lines += ["", "Every set:", ""]
    lines += _targets(all_results, races, timed)
    lines += ["", "![score](maze2d-score.png)", "", "![latency](maze2d-latency.png)", ""]
    _write(RESULTS / "maze2d.md", "\n".join(lines))
    _plots(all_results, races, set(headline.values()))


def _retrained(all_results: dict, name: str, suffix: str, what: str) -> str:
    """CTP 1 step of `name` with one stage retrained (the sets `<name>-<suffix><Z>`,
    maze2d_scale.py: `idseed`, the inverse dynamics on seed Z; `student`, the student for Z
    steps), in the order of Z; each cell names Z through the format string `what`. When `name`
    itself counts that stage's steps (`...-student<N>...`, `...-teacher<N>...`), `student` and
    `teacher` also take the sets named as it is but for a larger N: the same settings trained
    longer (for `teacher`, maze2d_scale.py's `--heads-from`: its student distilled again, for
    as many steps or more; a cell whose student is distilled longer names its steps too)."""
    patterns = [(re.compile(re.escape(name) + "-" + suffix + r"(\d+)"), 0)]
    own_student = 0
    if suffix in ("student", "teacher") and (own := re.search(rf"-{suffix}(\d+)", name)):
        head, tail = name[: own.start()], name[own.end() :]
        tail_pattern = re.escape(tail)
        if suffix == "teacher" and (student := re.search(r"-student(\d+)", tail)):
            own_student = int(student[1])
            before, after = re.escape(tail[: student.start()]), re.escape(tail[student.end() :])
            tail_pattern = before + r"-student(\d+)" + after
        pattern = re.compile(re.escape(head) + rf"-{suffix}(\d+)" + tail_pattern)
        patterns.append((pattern, int(own[1])))
    cells = []
    for other, results in all_results.items():
        m = next(
            (m for p, above in patterns if (m := p.fullmatch(other)) and int(m[1]) > above), None
        )
        student = int(m[2]) if m is not None and m.lastindex == 2 else own_student
        if m is None or student < own_student:
            continue
        ctp = next((r for r in results if (r["sampler"], r["steps"]) == ("ctm", 1)), None)
        if ctp:
            longer = f", student {student:,} steps" if student > own_student else ""
            stages = what.format(int(m[1])) + longer
            cell = f"{_fmt(ctp['normalized_score'])} (n={ctp['episodes']}, {stages})"
            cells.append(((int(m[1]), student), cell))
    return "; ".join(cell for _, cell in sorted(cells)) or "not run"


def _fewer_candidate_runs(name: str) -> list[dict]:
    """CTP 1 step of `name` with another number of candidates per decision than 50 (`-n<N>`
    runs, all fewer so far; one: no critic choice), by N and then seed set."""
    return [r for r in _candidate_runs(name) if (r["sampler"], r["steps"]) == ("ctm", 1)]


def _candidates(r: dict) -> str:
    """'one candidate' or 'N candidates'."""
    return "one candidate" if r["candidates"] == 1 else f"{r['candidates']} candidates"


def _fewer_candidates(name: str) -> str:
    """The headline cell of `_fewer_candidate_runs`."""
    cells = [
        f"{_fmt(r['normalized_score'])} (N = {r['candidates']}, n={r['episodes']}, seeds "
        f"{_seeds(r)})"
        for r in _fewer_candidate_runs(name)
    ]
    return "; ".join(cells) or "not run"


def _one_candidate_sweep(name: str) -> dict[str, dict]:
    """{evaluation: result} of `name` with one candidate on the first start seeds (0-...), for
    every sampler setting in PLAN that ran so: the one-candidate steps sweep."""
    return {
        f"{r['sampler']}-{r['steps']}": r
        for r in _candidate_runs(name)
        if r["candidates"] == 1 and r.get("seed", 0) == 0
    }


def _one_candidate_table(all_results: dict) -> list[str]:
    """Every set with one-candidate evaluations of both samplers: its score at every step
    count, and CTP 1 step minus diffusion K = 20 paired on the same episodes."""
    rows = []
    for name in all_results:
        sweep = _one_candidate_sweep(name)
        if not {"ctm", "diffusion"} <= {_split(key)[0] for key in sweep}:
            continue
        cells = [
            f"{_fmt(sweep[key]['normalized_score'])} (n={sweep[key]['episodes']})"
            if key in sweep
            else "not run"
            for key in PLAN
        ]
        both = "ctm-1" in sweep and "diffusion-20" in sweep
        paired = _paired(sweep["ctm-1"], sweep["diffusion-20"]) if both else "not run"
        rows.append(f"| {_label(name)} | {' | '.join(cells)} | {paired} |")
    if not rows:
        return []
    names = [
        f"CTP {k} step{'s' * (k > 1)}" if sampler == "ctm" else f"diffusion K={k}"
        for sampler, k in map(_split, PLAN)
    ]
    return [
        "",
        "## One candidate per decision, every sampler",
        "",
        "The same checkpoints planning one candidate per decision (`ctp evaluate --candidates",
        "1`, start seeds 0-...), so the critic has nothing to choose and each sampler's plan is",
        "executed as drawn. The last column is CTP 1 step minus diffusion K = 20, episode by",
        "episode on the same start seeds.",
        "",
        f"| maze | {' | '.join(names)} | CTP 1 step minus diffusion K=20, paired |",
        "|---|" + "---|" * (len(PLAN) + 1),
        *rows,
    ]


def _headline(all_results: dict, headline: dict) -> list[str]:
    """One row per maze: its preset set's CTP 1 and 2 steps and diffusion K = 20, CTP 1 step
    re-run on other start seeds, with the inverse dynamics retrained on other seeds, with the
    student distilled for longer, with the teacher trained longer and with one candidate,
    diffusion K = 20 with one candidate, beside the paper's numbers."""
    lines = [
        "| maze | set | CTP 1 step (ours) | CTP 1 step, other seeds (ours) | CTP 1 step, inverse dynamics retrained on other seeds (ours) | CTP 1 step, student distilled longer (ours) | CTP 1 step, teacher trained longer (ours) | CTP 1 step, fewer candidates (ours) | CTP 2 steps (ours) | diffusion K=20 (ours) | diffusion K=20, one candidate (ours) | paper CTP | paper Diffuser | paper RACTD |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env_id in MAZES.values():
        p = PAPER[env_id]
        name = headline.get(env_id)
        if name is None:
            cells = ["no committed set trains as the preset does today", *["-"] * 9]
        else:
            by = {(r["sampler"], r["steps"]): r for r in all_results.get(name, [])}
            sweep = _one_candidate_sweep(name)
            reseeded = "; ".join(
                f"{_fmt(r['normalized_score'])} (n={r['episodes']}, seeds {_seeds(r)})"
                for r in _reruns(name, "ctm-1", "fp32")
            )
            cells = [
                f"`{name}`",
                _cell(by, ("ctm", 1)),
                reseeded or "not run",
                _retrained(all_results, name, "idseed", "seed {:,}"),
                _retrained(all_results, name, "student", "{:,} student steps"),
                _retrained(all_results, name, "teacher", "{:,} teacher steps"),
                _fewer_candidates(name),
                *(_cell(by, key) for key in [("ctm", 2), ("diffusion", 20)]),
                _cell(sweep, "diffusion-20"),
            ]
        lines.append(
            f"| {env_id} | {' | '.join(cells)} | {p['CTP'][0]} ± {p['CTP'][1]} | "
            f"{p['Diffuser'][0]} ± {p['Diffuser'][1]} | {p['RACTD'][0]} ± {p['RACTD'][1]} |"
        )
    return lines


def _arrival(r: dict) -> str:
    """Two table cells: the median step of the first goal hit over the episodes with one, and
    the share of the steps from each first hit on (T - f + 1, f 1-based) spent at the goal
    (Maze2D's reward is 1 there and 0 elsewhere, so that is the return over them)."""
    if "episode_first_reward_steps" not in r:  # results written before the field existed
        return "- | -"
    hits = [
        (f, ret, T)
        for f, ret, T in zip(
            r["episode_first_reward_steps"], r["episode_returns"], r["episode_lengths"], strict=True
        )
        if f is not None
    ]
    if not hits:
        return "- | -"
    median = float(np.median([f for f, _, _ in hits]))
    stays = sum(ret for _, ret, _ in hits) / sum(T - f + 1 for f, _, T in hits)
    return f"{median:.0f} | {100 * stays:.0f} %"


def _budget(stage: dict) -> str:
    return f"{stage['steps']:,} x {stage['batch_size']} @ {stage['lr']:g}"


def _training_table(env_ids: list[str]) -> list[str]:
    """Steps x batch @ learning rate per stage, width, depth, H and M: each checkpoint's
    config.json next to the `paper` preset of the same task."""
    from ctp.config import preset

    lines = [
        "| maze | settings | width / depth | H / M | teacher | student | inverse dynamics | critic | trained |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in env_ids:
        path = CHECKPOINTS / name / "config.json"
        if not path.is_file():
            continue
        meta = json.loads(path.read_text())
        paper = json.loads(preset("paper", _env(name)).to_json())
        for setting, cfg, when in (
            (f"`{meta['config']['preset']}` preset", meta["config"], meta["created"]),
            ("paper", paper, None),
        ):
            t, m, d = cfg["train"], cfg["model"], cfg["data"]
            trained = "-" if when is None else f"{when['device']}, {when['date'][:10]}"
            lines.append(
                f"| {_label(name)} | {setting} | {m['d_model']} / {m['depth']} | "
                f"{d['horizon']} / {d['stride']} | {_budget(t['teacher'])} | "
                f"{_budget(t['student'])} | {_budget(t['inverse_dynamics'])} | "
                f"{_budget(t['critic'])} | {trained} |"
            )
    return lines


def _verdict(ok: bool, miss: float, unit: str = "") -> str:
    """ "met", or by how much it was missed (two decimals where one would read 0.0)."""
    return "met" if ok else f"missed by {miss:.{1 if miss >= 0.05 else 2}f}{unit}"


def _targets(all_results: dict, races: dict, timed: set) -> list[str]:
    """The issue's targets, met or missed, one list item per set with its verdicts below it; the
    10-minute U-Maze evaluation for the sets in `timed`."""
    groups: dict[str, list[str]] = {}
    for name, results in all_results.items():
        by = {(r["sampler"], r["steps"]): r for r in results}
        if ("ctm", 1) not in by:
            continue
        out = groups.setdefault(name, [])
        ctp = by[("ctm", 1)]
        ours = ctp["normalized_score"]["mean"]
        diffuser = PAPER[_env(name)]["Diffuser"][0]
        out.append(
            f"CTP-1 {ours:.1f} (n={ctp['episodes']}) vs paper Diffuser {diffuser}: "
            f"{_verdict(ours >= diffuser, diffuser - ours)}"
        )
        for r in _reruns(name, "ctm-1", "fp32"):
            again = r["normalized_score"]["mean"]
            out.append(
                f"CTP-1 on seeds {_seeds(r)} {again:.1f} (n={r['episodes']}) vs "
                f"paper Diffuser {diffuser}: {_verdict(again >= diffuser, diffuser - again)}"
            )
        fewer = _fewer_candidate_runs(name)
        for r in fewer:
            one = r["normalized_score"]["mean"]
            out.append(
                f"CTP-1 with {_candidates(r)} on seeds {_seeds(r)} {one:.1f} "
                f"(n={r['episodes']}) vs paper Diffuser {diffuser}: "
                f"{_verdict(one >= diffuser, diffuser - one)}"
            )
        if ("diffusion", 20) in by:
            d20 = by[("diffusion", 20)]
            n, d20_mean = d20["episodes"], d20["normalized_score"]["mean"]
            same = float(np.mean(ctp["episode_scores"][:n]))  # episode i starts from seed + i
            out.append(
                f"CTP-1 {ours:.1f} vs our diffusion-20 {d20_mean:.1f} (n={n}); on "
                f"the same {n} episodes CTP-1 scores {same:.1f}: "
                f"{_verdict(same >= d20_mean, d20_mean - same)}"
            )
            for r in fewer:
                if r.get("seed", 0) == d20.get("seed", 0) and r["episodes"] >= n:
                    one_same = float(np.mean(r["episode_scores"][:n]))
                    out.append(
                        f"CTP-1 with {_candidates(r)} on the same {n} episodes "
                        f"{one_same:.1f} vs our diffusion-20 {d20_mean:.1f}: "
                        f"{_verdict(one_same >= d20_mean, d20_mean - one_same)}"
                    )
        else:
            out.append("CTP-1 vs our diffusion-20: not measured (diffusion-20 not run)")
        sweep = _one_candidate_sweep(name)
        if "ctm-1" in sweep and "diffusion-20" in sweep:
            one, d20 = sweep["ctm-1"], sweep["diffusion-20"]
            n = min(one["episodes"], d20["episodes"])
            one_mean = float(np.mean(one["episode_scores"][:n]))
            d20_mean = float(np.mean(d20["episode_scores"][:n]))
            out.append(
                f"with one candidate each, on the same {n} episodes, CTP-1 "
                f"{one_mean:.1f} vs our diffusion-20 {d20_mean:.1f}: "
                f"{_verdict(one_mean >= d20_mean, d20_mean - one_mean)}"
            )
        if name in timed:
            out += _eval_time_targets(name, ctp)
    for name, race in _each_race(races):
        out = groups.setdefault(name, [])
        for precision, r in _precisions(race):
            ratio, ceiling = r["ratio_20_over_1"], r["ratio_ceiling"]
            ctp_ms = r["latency_ms"]["ctm-1"]["median_ms"]
            need = max(30.0, 0.9 * ceiling)
            out.append(
                f"{precision}: latency ratio {ratio:.1f}x{_ratio_spread(r)} "
                "(target >= 30x and "
                f">= 90 % of {ceiling:.1f}x: {_verdict(ratio >= need, need - ratio, 'x')}); "
                f"CTP-1 {ctp_ms:.1f} ms (target <= 15 ms: {_verdict(ctp_ms <= 15, ctp_ms - 15, ' ms')}); "
                f"{_machine(race)}, commit {race['git_commit'][:7]}"
            )
    return [
        line
        for name, out in groups.items()
        for line in [f"- {_label(name)}:"] + [f"  - {text}" for text in out]
    ]


def _unfinished() -> list[str]:
    """A section on the evaluations stopped part-way whose parts wait in results/maze2d/*.partial
    for `ctp evaluate ... --resume` (ctp.eval.resume); none of their episodes is in a table."""
    from ctp.eval.resume import joined

    rows = []
    for folder in sorted(OUT.glob("*.json.partial")):
        parts = [json.loads(p.read_text()) for p in sorted(folder.glob("part-*.json"))]
        if not parts:
            continue
        key, infos = parts[0]["key"], [part["part"] for part in parts]
        done = sum(len(part["run"]["episodes"]) for part in parts)
        machines = joined([info["device"] for info in infos])
        commits = joined([info["git_commit"][:7] for info in infos])
        rows.append(
            f"- `{folder.name[: -len('.json.partial')]}`: {key['sampler']} {key['steps']}, "
            f"{key['candidates']} candidates, seed {key['seed']}: {done} of {key['episodes']} "
            f"episodes saved by {len(infos)} part(s) ({commits}; {machines}); "
            f"`{infos[-1]['command']}`"
        )
    if not rows:
        return []
    return [
        "",
        "## Unfinished evaluations",
        "",
        "Stopped part-way (a session ended); their finished episodes are saved and the command",
        "with `--resume` goes on from them. No table above counts them until they finish.",
        "",
        *rows,
    ]


def _reruns(name: str, evaluation: str = "*", precision: str | None = None) -> list[dict]:
    """Evaluations of `name` re-run with other settings than the first: from other start seeds
    (`--seed N`, or `ctp evaluate --seed N`: results/maze2d/<run>-<evaluation>-seed<N>.json, the
    same checkpoints on episodes that no setting was picked on) and/or in bf16
    (`ctp evaluate --precision bf16`: <run>-<evaluation>-bf16[-seed<N>].json). In PLAN, precision
    and seed order; only those of `precision` ("fp32" or "bf16") when given."""
    pattern = re.compile(re.escape(name) + r"-(ctm-\d+|diffusion-\d+)(-bf16)?(?:-seed(\d+))?\.json")
    found = []
    for path in OUT.glob(f"{name}-{evaluation}-*.json"):
        m = pattern.fullmatch(path.name)
        if m is None or m[1] not in PLAN or not (m[2] or m[3]):
            continue
        if precision is None or precision == ("bf16" if m[2] else "fp32"):
            found.append(((PLAN.index(m[1]), bool(m[2]), int(m[3] or 0)), path))
    return [json.loads(path.read_text()) for _, path in sorted(found)]


def _candidate_runs(name: str) -> list[dict]:
    """Evaluations of `name` with another number of candidates than the planner's 50 (`ctp
    evaluate --candidates N`: results/maze2d/<run>-<evaluation>-n<N>[-seed<S>].json), in PLAN,
    N and seed order; diffusion ones not run on `name` come from its teacher source
    (`teacher_source`; for one candidate, the critic may differ), one-candidate CTP ones from
    the source of its refitted critic (`one_candidate_source`)."""
    found = {}
    ctp_source = one_candidate_source(name)
    sources = [name, teacher_source(name), teacher_source(name, True), ctp_source]
    for run in dict.fromkeys(sources):
        if run is None:
            continue
        pattern = re.compile(
            re.escape(run) + r"-(ctm-\d+|diffusion-\d+)(-n(\d+)(?:-seed(\d+))?)\.json"
        )
        for path in OUT.glob(f"{run}-*-n*.json"):
            m = pattern.fullmatch(path.name)
            key = (PLAN.index(m[1]), int(m[3]), int(m[4] or 0)) if m and m[1] in PLAN else None
            if (
                key is not None
                and key not in found
                and (
                    run == name
                    or m[1].startswith("diffusion")
                    or (run == ctp_source and m[3] == "1")
                )
                and (r := _evaluation(name, m[1], m[2])) is not None
            ):
                found[key] = r
    return [found[key] for key in sorted(found)]


def _paired(a: dict, b: dict) -> str:
    """a's score minus b's, episode by episode, mean ± s.e., where both start from the same
    seed; over the first n episodes of both when one ran fewer (episode i starts from seed + i),
    which the cell then names."""
    if a.get("seed", 0) != b.get("seed", 0):
        return "other episodes"
    n = min(a["episodes"], b["episodes"])
    d = np.asarray(a["episode_scores"][:n]) - np.asarray(b["episode_scores"][:n])
    first = "" if a["episodes"] == b["episodes"] else f" (first {n})"
    return f"{d.mean():+.1f} ± {d.std(ddof=1) / np.sqrt(n):.1f}{first}"


def _candidates_table(all_results: dict) -> list[str]:
    """Every evaluation with another number of candidates, beside the same set and sampler
    with the planner's own 50 on the same start seeds (the first evaluation, or a re-run)."""
    rows = []
    for name, results in all_results.items():
        for r in _candidate_runs(name):
            same = [
                x
                for x in [*results, *_reruns(name, precision="fp32")]
                if (x["sampler"], x["steps"]) == (r["sampler"], r["steps"])
            ]
            seeds = [x for x in same if x.get("seed", 0) == r.get("seed", 0)]
            base = (seeds or same or [None])[0]
            rows.append(
                f"| {_label(name)} | {r['sampler']} {r['steps']} | {r['candidates']} | "
                f"{_seeds(r)} | {_fmt(r['normalized_score'])} (n={r['episodes']}) | "
                f"{_paired(r, base) if base else 'not run'} | {r['success_rate']:.2f} | "
                f"{_arrival(r)} |"
            )
    if not rows:
        return []
    return [
        "",
        "## Fewer candidates",
        "",
        "The same checkpoints planning with fewer candidate plans per decision (`ctp evaluate",
        "--candidates N`; with one the critic has nothing to choose). Paired: the score minus",
        "the same set's and sampler's with 50 candidates, episode by episode on the same seeds",
        "(over the first n episodes where one of the two ran fewer). The runs on validation",
        "seeds that chose among N and a critic ensemble's beta are in `maze2d-selection.md`.",
        "",
        "| maze | sampler | candidates | seeds | normalized score | against 50 candidates, paired | success | first arrival | stays |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]


CRITIC_VARIANT = re.compile(
    r"(?:-absorbing)?(?:-critic\d+)?(?:-expectile\d+(?:\.\d+)?)?"
    r"(?:-critics\d+-pessimism\d+(?:\.\d+)?)?$"
)
ENSEMBLE = re.compile(r"-critics\d+-pessimism\d+(?:\.\d+)?$")


def critic_source(name: str) -> str | None:
    """The set a refitted critic's set (`<source>[-absorbing][-critic<C>][-expectile<tau>]`,
    maze2d_scale.py) copied every other stage from, or a critic ensemble's set
    (`<source>-critics<K>-pessimism<beta>`, maze2d_critics.py) its one-critic source; None for
    a set with the preset's critic."""
    source = ENSEMBLE.sub("", name)
    if source == name:
        source = CRITIC_VARIANT.sub("", name)
    return None if source == name else source


def _same_evaluation(name: str, r: dict) -> dict | None:
    """`name`'s evaluation with r's sampler, steps, candidates and first seed (fp32), if run."""
    key = (r["sampler"], r["steps"], r.get("candidates", 50), r.get("seed", 0))
    runs = [*_first_evaluations(name), *_reruns(name, precision="fp32"), *_candidate_runs(name)]
    same = [
        x
        for x in runs
        if (x["sampler"], x["steps"], x.get("candidates", 50), x.get("seed", 0)) == key
    ]
    return same[0] if same else None


def _first_evaluations(name: str) -> list[dict]:
    """`name`'s first evaluations (50 candidates, seeds from 0), in PLAN order."""
    return [r for evaluation in PLAN if (r := _evaluation(name, evaluation))]


def _score(r: dict) -> str:
    return f"{_fmt(r['normalized_score'])} (n={r['episodes']})"


def _critic_table(all_results: dict) -> list[str]:
    """Every evaluation of a set with a refitted critic, beside its source set's same
    evaluation (same sampler, steps, candidates and seeds), paired episode by episode."""
    rows = []
    for name, results in all_results.items():
        source = critic_source(name)
        if source is None:
            continue
        runs = [*results, *_reruns(name, precision="fp32"), *_candidate_runs(name)]
        for r in [r for r in runs if "borrowed_from" not in r]:  # this set's own runs only
            base = _same_evaluation(source, r)
            paired = "not run" if base is None else _paired(r, base)
            theirs = "not run" if base is None else _score(base)
            rows.append(
                f"| {_label(name)} | {r['sampler']} {r['steps']} | {r.get('candidates', 50)} | "
                f"{_seeds(r)} | {_score(r)} | {theirs} | {paired} | {r['success_rate']:.2f} | "
                f"{_arrival(r)} |"
            )
    if not rows:
        return []
    return [
        "",
        "## Refitted critics",
        "",
        "Sets whose critic alone was fitted again (`benchmarks/maze2d_scale.py --absorbing-end`,",
        "`--critic-steps`, `--critic-expectile`; or K critics, `benchmarks/maze2d_critics.py`) on",
        "top of a source set, every other stage copied. Paired: the score minus the source",
        "set's with the same sampler, steps, candidates and seeds, episode by episode. With one",
        "candidate the critic has no say.",
        "",
        "| set | sampler | candidates | seeds | normalized score | source set's | paired | success | first arrival | stays |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]


def _seeds(r: dict) -> str:
    """The start seeds of an evaluation's episodes: episode i starts from seed + i."""
    first = r.get("seed", 0)
    return f"{first}-{first + r['episodes'] - 1}"


def _ratio_spread(r: dict) -> str:
    """The quartiles of a race's per-round ratio, where recorded."""
    q = r.get("ratio_rounds")
    return "" if q is None else f", rounds' quartiles {q['q25']:.1f}-{q['q75']:.1f}x"


FIGURE_SETTINGS = ("fp32", "fp32, 2 threads")  # the latency figure's rows of a race


def _figure_races(races: dict) -> list[tuple[str, dict]]:
    """[(run, race)]: per run and machine (device), the race with the most settings measured
    (of equals the first listed: untagged, then by tag), the one the latency figure draws; the
    rest are in the tables."""
    out = []
    for name, found in races.items():
        best: dict[str, dict] = {}
        for race in found:
            have = best.get(race["device"])
            if have is None or len(_precisions(race)) > len(_precisions(have)):
                best[race["device"]] = race
        out += [(name, race) for race in best.values()]
    return out


def _cpu(race: dict) -> str:
    """The race's device without the thread count its provenance appends."""
    return re.sub(r" \(\d+ threads\)$", "", race["device"])


def _kept(race: dict) -> str:
    """ ", freed memory kept" where the race (or evaluation) ran so, else ""."""
    return ", freed memory kept" if race.get("malloc") else ""


def _figure_kind(race: dict, setting: str) -> str:
    """The latency figure's legend entry of one race's row: machine, precision, threads."""
    threads = 2 if setting == "fp32, 2 threads" else int(race.get("threads", 1))
    return f"{_cpu(race)}{_kept(race)}, fp32, {threads} thread{'s' if threads > 1 else ''}"


def _machine(race: dict) -> str:
    """The race's device, and the allocator setting where the race kept freed memory."""
    return race["device"] + _kept(race)


def _each_race(races: dict) -> list[tuple[str, dict]]:
    """[(run, race)] over every race of every run in `races` ({run: [races]})."""
    return [(name, race) for name, found in races.items() for race in found]


def _precisions(race: dict) -> list[tuple[str, dict]]:
    """[(precision, measurements)] of one latency race: fp32, then bf16 autocast, fp32 with
    torch.compile, fp32 on two threads, both at once, and fp32 on two planner workers where
    measured."""
    out = [("fp32", race)]
    if "bf16" in race:
        out.append(("bf16 autocast", race["bf16"]))
    if "compiled" in race:
        out.append(("fp32, torch.compile", race["compiled"]))
    if "two_threads" in race:
        out.append(("fp32, 2 threads", race["two_threads"]))
    if "compiled_two_threads" in race:
        out.append(("fp32, torch.compile, 2 threads", race["compiled_two_threads"]))
    if "two_workers" in race:
        out.append(("fp32, 2 workers x 1 thread", race["two_workers"]))
    return out


def _timing_runs(name: str) -> list[dict]:
    """Re-runs of the CTP-1 evaluation under torchrun: results/maze2d/<run>-ctm-1-procs<K>.json
    (and <run>-ctm-1-procs<K>-<tag>.json: another machine or allocator setting)."""
    return [json.loads(p.read_text()) for p in sorted(OUT.glob(f"{name}-ctm-1-procs*.json"))]


def _eval_time_targets(name: str, ctp: dict) -> list[str]:
    """The 150-episode U-Maze wall-clock target, for the benchmark's own CTP-1 evaluation and
    for every timing run beside it (`ctp evaluate` under torchrun, written to
    results/maze2d/<env>-ctm-1-procs<K>.json, and the bf16 re-runs of the same episodes), each
    compared episode by episode with the first."""
    out = []
    bf16 = [r for r in _reruns(name, "ctm-1", "bf16") if r.get("seed", 0) == ctp.get("seed", 0)]
    for r in [ctp, *_timing_runs(name), *bf16]:
        if r["episodes"] < 150:
            continue
        minutes = r["wall_seconds"] / 60
        same = sum(a == b for a, b in zip(r["episode_scores"], ctp["episode_scores"], strict=False))
        out.append(
            f"150-episode CTP-1 evaluation ({r.get('precision', 'fp32')}) "
            f"{minutes:.1f} min with "
            f"{r.get('processes', 1)} process(es) on {_machine(r)}, {r['num_envs']} envs at a time "
            f"per process (target <= 10 min: {_verdict(minutes <= 10, minutes - 10, ' min')})"
            + ("" if r is ctp else f"; {same} of {r['episodes']} episode scores equal the above")
        )
    return out


def _short(name: str) -> str:
    """A run's name without its maze: the legend label of its curve."""
    return name.removeprefix(_env(name)).lstrip("-") or "joined"


SAMPLER_NAMES = {"ctm": "CTP", "diffusion": "diffusion (Heun)"}


def _score_series(all_results: dict, headline: set[str]) -> dict[str, list[tuple]]:
    """{maze: [(label, sampler, linestyle, [(steps, mean, stderr), ...]), ...]}: the score
    figure's curves, the headline set's only, by sampler, with 50 candidates (solid) and with
    one on the first start seeds (dashed). Where some evaluations ran fewer episodes (n), they
    are a dotted curve of their own, beside every longer one's first n episodes (the same start
    seeds), never joined to the full ones."""
    series = {env_id: [] for env_id in MAZES.values()}
    for name in sorted(n for n in headline if _env(n) in series):
        for results, what, style in (
            (all_results.get(name, []), "50 candidates (ours)", "-"),
            (list(_one_candidate_sweep(name).values()), "one candidate (ours)", "--"),
        ):
            counts = sorted({r["episodes"] for r in results}, reverse=True)
            for n in counts:
                for sampler, sampler_name in SAMPLER_NAMES.items():
                    rows = sorted(
                        (r for r in results if r["sampler"] == sampler and r["episodes"] >= n),
                        key=lambda r: r["steps"],
                    )
                    if n == counts[0]:
                        points = [
                            (r["steps"], *(r["normalized_score"][k] for k in ("mean", "stderr")))
                            for r in rows
                        ]
                        label, line = f"{sampler_name}, {what}", style
                    else:
                        points = [(r["steps"], *_first_n(r, n)) for r in rows]
                        label, line = f"{sampler_name}, {what}, first {n} episodes", ":"
                    if points:
                        series[_env(name)].append((label, sampler, line, points))
    return series


def _first_n(r: dict, n: int) -> tuple[float, float]:
    """Mean and standard error of an evaluation's first n episode scores."""
    scores = np.asarray(r["episode_scores"][:n], dtype=float)
    return float(scores.mean()), float(scores.std(ddof=1) / np.sqrt(n))


def _plots(all_results: dict, races: dict, headline: set[str]) -> None:
    """maze2d-score.png: per maze, the `_score_series` curves and the paper's CTP and Diffuser
    scores as labelled reference lines; maze2d-latency.png: decision latency against steps from
    the headline sets' latency races (every race if none has one), coloured by sampler, marked
    by set, styled by machine and precision. Log x-axes. The other sets are in the tables only."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from ctp.eval.resume import joined

    markers = {"ctm": "o", "diffusion": "s"}
    colors = {"ctm": "tab:blue", "diffusion": "tab:red"}
    series = _score_series(all_results, headline)

    fig, axes = plt.subplots(1, len(MAZES), figsize=(15, 6.5), sharey=True)
    for ax, env_id in zip(axes, MAZES.values(), strict=True):
        for label, sampler, style, points in series[env_id]:
            steps, means, stderrs = zip(*points, strict=True)
            ax.errorbar(
                steps,
                means,
                yerr=stderrs,
                marker=markers[sampler],
                color=colors[sampler],
                linestyle=style,
                mfc=None if style == "-" else "none",
                capsize=2,
                label=label,
            )
        for method, style in (("CTP", ":"), ("Diffuser", "-.")):
            ax.axhline(PAPER[env_id][method][0], color="grey", linestyle=style, linewidth=1)
            ax.annotate(
                f"paper {method} (reference)",
                (0.02, PAPER[env_id][method][0]),
                xycoords=("axes fraction", "data"),
                textcoords="offset points",
                xytext=(0, 3),
                fontsize=7,
                color="dimgrey",
            )
        ax.set_title(env_id)
        ax.set_xscale("log")
        ax.set_xlim(0.8, 50)  # every panel on PLAN's 1 .. 40 steps
        ax.set_xlabel("steps (CTM jumps or Heun steps K)")
        if ax.get_legend_handles_labels()[0]:  # below the panel, clear of every point
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13))
    axes[0].set_ylabel("normalized score (D4RL), mean ± s.e.")
    fig.suptitle("Headline checkpoint set of each maze (the `cpu` preset); other sets: maze2d.md")
    fig.tight_layout()
    fig.savefig(RESULTS / "maze2d-score.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 5))
    shown = _figure_races({n: r for n, r in races.items() if n in headline} or races)
    single = len({_env(n) for n, _ in shown}) == len({n for n, _ in shown})  # name the maze only
    machines = sorted({_cpu(race) for _, race in shown})
    # colour: sampler; marker: checkpoint set; line style: machine and precision
    sets = list(dict.fromkeys(name for name, _ in shown))
    set_markers = dict(zip(sets, itertools.cycle("o^sDvP"), strict=False))
    kinds = list(
        dict.fromkeys(
            _figure_kind(race, p)
            for _, race in shown
            for p, _ in _precisions(race)
            if p in FIGURE_SETTINGS
        )
    )
    dashes = ["-", ":", "--", "-.", (0, (6, 2)), (0, (3, 1, 1, 1, 1, 1))]
    kind_styles = dict(zip(kinds, itertools.cycle(dashes), strict=False))
    for name, race in shown:
        for precision, r in _precisions(race):
            if precision not in FIGURE_SETTINGS:
                continue
            lat = r["latency_ms"]
            for sampler in SAMPLER_NAMES:
                xs = sorted(_split(k)[1] for k in lat if _split(k)[0] == sampler)
                ys = [lat[f"{sampler}-{x}"]["median_ms"] for x in xs]
                line = {"linestyle": kind_styles[_figure_kind(race, precision)], "mfc": "none"}
                ax.plot(xs, ys, marker=set_markers[name], color=colors[sampler], **line)
    proxies = [Line2D([], [], color=colors[k], label=v) for k, v in SAMPLER_NAMES.items()]
    proxies += [
        Line2D(
            [],
            [],
            color="black",
            marker=m,
            linestyle="none",
            mfc="none",
            label=_env(n) if single else f"{_env(n)} {_short(n)}",
        )
        for n, m in set_markers.items()
    ]
    proxies += [
        Line2D([], [], color="grey", linestyle=st, label=k) for k, st in kind_styles.items()
    ]
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("steps (CTM jumps or Heun steps K)")
    ax.set_ylabel("decision latency (ms, median, 1 env x 50 candidates)")
    ax.set_title(
        f"{joined(machines)}\neach machine's race with the most settings, fp32 on one and two "
        "threads; every race: maze2d.md",
        fontsize=8,
    )
    if shown:
        ax.legend(handles=proxies, fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "maze2d-latency.png", dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mazes", nargs="+", default=list(MAZES), choices=list(MAZES))
    parser.add_argument("--evals", nargs="*", default=PLAN, choices=PLAN, help="which to run")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument(
        "--paths",
        default=DEFAULT_PATHS,
        choices=list(RUNS),
        help="training data (docs/choices.md)",
    )
    parser.add_argument("--episodes", type=int, default=150)
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="episode i starts from seed + i; other than 0 writes <run>-<evaluation>-seed<N>.json",
    )
    parser.add_argument("--expensive-episodes", type=int, default=30)
    parser.add_argument("--expensive-from", type=int, default=10, help="diffusion K from which")
    parser.add_argument("--envs", type=int, default=16, help="environments stepped together")
    parser.add_argument("--no-latency", dest="latency", action="store_false")
    parser.add_argument("--rerun-latency", action="store_true", help="replace a measured race")
    parser.add_argument(
        "--latency-tag",
        default="",
        help="write the race to <set>-latency-<tag>.json, beside the races of other machines",
    )
    parser.add_argument(
        "--race-only",
        action="store_true",
        help="race the committed sets of --mazes and stop: no data, no training, no evaluations",
    )
    parser.add_argument(
        "--latency-threads", type=int, default=0, help="torch threads for the race (0: as trained)"
    )
    parser.add_argument(
        "--latency-rounds", type=int, default=10, help="interleaved rounds of the race"
    )
    parser.add_argument(
        "--latency-bf16",
        action="store_true",
        help="also race under bf16 autocast (pays on CPUs with AMX; docs/choices.md)",
    )
    parser.add_argument(
        "--latency-compile",
        action="store_true",
        help="also race in fp32 with the denoisers under torch.compile (docs/choices.md)",
    )
    parser.add_argument(
        "--latency-two-threads",
        action="store_true",
        help="also race in fp32 on two torch threads (the issue's 2 CPU cores)",
    )
    parser.add_argument(
        "--latency-compile-two-threads",
        action="store_true",
        help="also race in fp32 with the denoisers under torch.compile on two torch threads",
    )
    parser.add_argument(
        "--latency-two-workers",
        action="store_true",
        help="also race in fp32 with the candidates split between two planner workers of one "
        "torch thread each (Planner(workers=2))",
    )
    parser.add_argument(
        "--keep-freed-memory",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="keep freed memory in the C heap for the whole run, as the ctp command line does "
        "(ctp.memory, glibc only; recorded as 'malloc' in the run's races and results)",
    )
    parser.add_argument("--report-only", action="store_true", help="rewrite the report and stop")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    args = parser.parse_args()

    from ctp.memory import keep_freed_memory
    from ctp.provenance import git_commit

    git_commit()  # pin the commit this process's code comes from
    if args.keep_freed_memory:
        keep_freed_memory()  # where the C library has no mallopt, nothing changes or is recorded
    # One thread: on the 2-core machines measured here two threads run 3.5x slower.
    torch.set_num_threads(int(os.environ.get("CTP_THREADS", "1")))
    if args.race_only:
        for maze in args.mazes:
            race_set(MAZES[maze], args)
    elif not args.report_only:
        for maze in args.mazes:
            run_maze(MAZES[maze], args)
    write_report()
    print((RESULTS / "maze2d.md").read_text())


if __name__ == "__main__":
    main()
