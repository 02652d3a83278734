"""The `ctp` command line: thin wrappers that parse a typed config and call a library function.

Subcommands: data generate, data info, envs, train, evaluate, demo. Bad input (a file, a value, an
id) prints one line `ctp: error: ...` and exits with status 2, never a traceback.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from ctp.errors import CTPError


@dataclass(frozen=True)
class DataGenerate:
    """Regenerate a D4RL Maze2D dataset with D4RL's waypoint-controller recipe."""

    env_id: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="ENV_ID")]
    """maze2d-umaze-v1, maze2d-medium-v1 or maze2d-large-v1."""
    out: Path
    """Where to write the HDF5 file (D4RL layout)."""
    steps: int | None = None
    """Environment steps (default: the paper's 1e6 / 2e6 / 4e6)."""
    seed: int = 0
    """Random seed of resets, targets and waypoint jitter."""
    noisy: bool = False
    """Add N(0, 0.5^2) action noise (D4RL's --noisy)."""
    progress: bool = True
    """Show a progress bar."""


@dataclass(frozen=True)
class DataInfo:
    """Print what a dataset file holds: format, episodes, transitions, dimensions, rewards, NaN/inf."""

    path: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="PATH")]
    """A D4RL HDF5 file, a Minari dataset folder, or a file written by ctp."""
    json: bool = False
    """Print one JSON object instead of a table."""


@dataclass(frozen=True)
class Train:
    """Train teacher, CTM student, inverse dynamics and critic (or a subset) into a run folder."""

    env_id: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="ENV_ID")]
    """D4RL task id (ctp envs lists them), e.g. maze2d-umaze-v1."""
    dataset: Path
    """Offline dataset: D4RL HDF5, Minari folder, or ctp data generate output."""
    out: Path
    """Run folder; re-running the same command resumes an interrupted run."""
    preset: Literal["paper", "cpu", "demo", "tiny"] = "paper"
    """Configuration preset (docs/presets.md): the paper's appendix, or scaled for a CPU."""
    stages: tuple[Literal["teacher", "student", "inverse_dynamics", "critic"], ...] = (
        "teacher",
        "student",
        "inverse_dynamics",
        "critic",
    )
    """Stages to train, in the paper's order."""
    paths: Literal["episodes", "goal_arrivals"] | None = None
    """Training paths (default: the preset's); goal_arrivals is DV's Maze2D cut, critic r - 1, gamma 1."""
    inverse_dynamics_data: Literal["paths", "episodes"] | None = None
    """Inverse-dynamics windows: the training paths or the uncut episodes (default: the preset's)."""
    goal_inpainting: bool | None = None
    """Maze2D: also inpaint each window's last state, to plan to the goal (default: the preset's)."""
    join_timeouts: bool | None = None
    """Maze2D: one joined trajectory, or the per-target episodes cut at timeouts (default: preset's)."""
    absorbing_end: bool | None = None
    """Maze2D: the critic's return keeps each episode's last reward after its end (default: preset's)."""
    inverse_dynamics_relative: int | None = None
    """Leading state dims (x, y) the inverse dynamics sees relative to s_k (default: preset's)."""
    inverse_dynamics_target_dims: int | None = None
    """Leading dims of s_{k+M} the inverse dynamics reads, 0 all (default: the preset's)."""
    inverse_dynamics_noise: float | None = None
    """Std of noise on the normalised s_{k+M} when training the inverse dynamics (default: preset's)."""
    critic_expectile: float | None = None
    """tau of the critic's expectile loss in (0, 1); 0.5, the default, is the paper's MSE."""
    critic_ensemble: int | None = None
    """Critics fitted side by side from their own initialisations (default: the preset's, 1)."""
    device: str = "auto"
    """auto, cpu or cuda[:i]."""
    seed: int = 0
    """Training seed."""
    dry_run: bool = False
    """Print the resolved configuration and exit."""
    progress: bool = True
    """Show a progress bar per stage."""


@dataclass(frozen=True)
class Evaluate:
    """Roll out a trained planner and report D4RL normalized scores and decision latency."""

    run_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
    """A trained run folder."""
    episodes: int = 150
    """Episodes to run (the paper: 150)."""
    sampler: Literal["ctm", "diffusion"] = "ctm"
    """ctm: the CTP student; diffusion: the teacher with the Heun solver (the baseline)."""
    steps: int | None = None
    """CTM jumps, or Heun steps K for diffusion (default: the run's planner config)."""
    candidates: int | None = None
    """Candidate plans per decision (default: the run's planner config, 50)."""
    schedule: Literal["karras", "uniform"] | None = None
    """CTM jump times (default: the run's planner config)."""
    critic_pessimism: float | None = None
    """beta in a critic ensemble's plan score mean - beta * std (default: the run's planner config)."""
    envs: int = 10
    """Environments run in lock-step; their plans share one batched forward pass."""
    seed: int = 0
    """Seed of episode resets and planner noise."""
    goal_inpainting: bool = False
    """Maze2D: also fix the plan's last state to the goal (always on for a run trained with it)."""
    device: str = "auto"
    """auto, cpu or cuda[:i]."""
    precision: Literal["auto", "fp32", "bf16"] = "auto"
    """Planning arithmetic: auto is bf16 autocast on CUDA and fp32 on the CPU (bf16 pays there only with AMX)."""
    compile: bool = False
    """torch.compile the denoiser (any device; the first decisions wait for the compiler; a CPU needs a C++ compiler)."""
    workers: int = 1
    """CPU only: denoise each decision's candidates in this many row chunks on parallel threads (one torch thread each)."""
    out: Path | None = None
    """Results JSON (default: RUN_DIR/eval-<sampler>-<steps>.json); a PNG is written beside it."""
    plot: bool = True
    """Write the Maze2D picture of plans and trajectory."""
    progress: bool = True
    """Show a progress bar over episodes."""
    resume: bool = False
    """Go on with the unfinished evaluation saved in OUT.partial/ (its settings must match)."""


@dataclass(frozen=True)
class Demo:
    """The embedded default: Maze2D U-Maze data, CTP training, evaluation and a latency race."""

    out: Path = Path("runs/demo")
    """Folder for the dataset, the run and the results."""
    episodes: int = 20
    """Evaluation episodes of CTP (1 step)."""
    dataset_steps: int = 1_000_000
    """Size of the generated U-Maze dataset (the paper's 1e6)."""
    seed: int = 0
    """Seed of data, training and evaluation."""
    progress: bool = True
    """Show progress bars."""


@dataclass(frozen=True)
class Envs:
    """List the D4RL task ids ctp knows, with dimensions and planning settings."""

    json: bool = False
    """Print JSON instead of a table."""


def _generate(cmd: DataGenerate) -> None:
    from ctp.datagen.maze2d import generate_maze2d

    summary = generate_maze2d(
        cmd.env_id, cmd.out, steps=cmd.steps, seed=cmd.seed, noisy=cmd.noisy, progress=cmd.progress
    )
    print(
        f"wrote {summary['path']}: {summary['steps']} steps, {summary['episodes']} episodes, "
        f"{summary['steps_per_s']:,.0f} steps/s"
    )


def _info(cmd: DataInfo) -> None:
    from ctp.data.info import dataset_info, format_info

    info = dataset_info(cmd.path)
    print(json.dumps(info, sort_keys=True) if cmd.json else format_info(info))


def _envs(cmd: Envs) -> None:
    from ctp.envs.registry import task_table

    tasks = {t.name: t for t in task_table().values()}
    rows = [
        {
            "id": t.name,
            "domain": t.domain,
            "obs_dim": t.obs_dim,
            "act_dim": t.act_dim,
            "max_steps": t.max_episode_steps,
            "H": t.horizon,
            "M": t.stride,
            "depth": t.depth,
            "steps": t.inference_steps,
            "aliases": list(t.aliases),
        }
        for t in sorted(tasks.values(), key=lambda t: (t.domain, t.name))
    ]
    if cmd.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'id':32} {'domain':10} {'obs':>4} {'act':>4} {'T':>5} {'H':>3} {'M':>3} {'depth':>5}")
    for r in rows:
        print(
            f"{r['id']:32} {r['domain']:10} {r['obs_dim']:4d} {r['act_dim']:4d} "
            f"{r['max_steps']:5d} {r['H']:3d} {r['M']:3d} {r['depth']:5d}"
        )


def _train(cmd: Train) -> None:
    from ctp.config import check_maze2d_switches, preset, with_paths
    from ctp.training.train import train

    cfg = preset(cmd.preset, cmd.env_id)
    if cmd.paths is not None:
        cfg = with_paths(cfg, cmd.paths)
    if cmd.inverse_dynamics_data is not None:
        data = dataclasses.replace(cfg.data, inverse_dynamics_data=cmd.inverse_dynamics_data)
        cfg = dataclasses.replace(cfg, data=data)
    for field in ("goal_inpainting", "join_timeouts", "absorbing_end"):
        if getattr(cmd, field) is not None:
            data = dataclasses.replace(cfg.data, **{field: getattr(cmd, field)})
            cfg = dataclasses.replace(cfg, data=data)
    check_maze2d_switches(cfg)
    for field in ("relative", "target_dims"):
        value = getattr(cmd, f"inverse_dynamics_{field}")
        if value is not None:
            heads = dataclasses.replace(cfg.heads, **{f"inverse_dynamics_{field}": value})
            cfg = dataclasses.replace(cfg, heads=heads)
    train_cfg = dataclasses.replace(cfg.train, device=cmd.device, seed=cmd.seed)
    if cmd.inverse_dynamics_noise is not None:
        train_cfg = dataclasses.replace(
            train_cfg, inverse_dynamics_noise=cmd.inverse_dynamics_noise
        )
    if cmd.critic_expectile is not None:
        if not 0.0 < cmd.critic_expectile < 1.0:
            raise CTPError(f"--critic-expectile {cmd.critic_expectile:g} must be in (0, 1)")
        train_cfg = dataclasses.replace(train_cfg, critic_expectile=cmd.critic_expectile)
    if cmd.critic_ensemble is not None:
        if cmd.critic_ensemble < 1:
            raise CTPError(f"--critic-ensemble {cmd.critic_ensemble} must be at least 1")
        heads = dataclasses.replace(cfg.heads, critic_ensemble=cmd.critic_ensemble)
        cfg = dataclasses.replace(cfg, heads=heads)
    cfg = dataclasses.replace(cfg, train=train_cfg)
    if cmd.dry_run:
        print(cfg.to_json())
        return
    if not cmd.dataset.exists():
        raise CTPError(f"dataset {cmd.dataset} does not exist")
    from ctp import distributed

    run = train(cfg, cmd.dataset, cmd.out, stages=cmd.stages, progress=cmd.progress)
    if distributed.launch_rank() == 0:
        print(f"trained {', '.join(cmd.stages)} into {run}")


def _evaluate(cmd: Evaluate) -> None:
    from ctp.eval.workflow import evaluate_run

    results, out, png = evaluate_run(
        cmd.run_dir,
        episodes=cmd.episodes,
        sampler=cmd.sampler,
        steps=cmd.steps,
        candidates=cmd.candidates,
        schedule=cmd.schedule,
        pessimism=cmd.critic_pessimism,
        num_envs=cmd.envs,
        seed=cmd.seed,
        goal_inpainting=cmd.goal_inpainting,
        device=cmd.device,
        amp={"auto": None, "fp32": False, "bf16": True}[cmd.precision],
        compile=cmd.compile,
        workers=cmd.workers,
        out=cmd.out,
        plot=cmd.plot,
        progress=cmd.progress,
        resume=cmd.resume,
    )
    from ctp import distributed
    from ctp.eval.report import format_results_table

    if distributed.launch_rank() != 0:
        return
    print(format_results_table([results]))
    print(f"results: {out}" + (f"\npicture: {png}" if png else ""))


def _demo(cmd: Demo) -> None:
    from ctp.demo import run_demo

    run_demo(
        cmd.out,
        episodes=cmd.episodes,
        dataset_steps=cmd.dataset_steps,
        seed=cmd.seed,
        progress=cmd.progress,
    )


_HANDLERS = {
    DataGenerate: _generate,
    DataInfo: _info,
    Envs: _envs,
    Train: _train,
    Evaluate: _evaluate,
    Demo: _demo,
}


def _parse(argv: list[str]):
    if argv and argv[0] == "data":
        return tyro.extras.subcommand_cli_from_dict(
            {"generate": DataGenerate, "info": DataInfo},
            args=argv[1:],
            prog="ctp data",
            description="Generate or inspect offline datasets.",
        )
    commands = {
        "envs": Envs,
        "train": Train,
        "evaluate": Evaluate,
        "demo": Demo,
    }
    if argv and argv[0] in commands:
        return tyro.cli(commands[argv[0]], args=argv[1:], prog=f"ctp {argv[0]}")
    return None


def _set_threads() -> None:
    """CPU threads for torch: $CTP_THREADS, else 1 on machines with at most 2 cores.

    On the 2-core machines this project is measured on, two threads trained and evaluated
    1.15-1.71x faster while nothing else ran, and 2.3-3.8x slower beside one other
    single-threaded job (benchmarks/threads.py, benchmarks/eval_threads.py; docs/presets.md).
    """
    import torch

    wanted = os.environ.get("CTP_THREADS")
    if wanted:
        if not wanted.isdigit() or int(wanted) < 1:
            raise CTPError(f"CTP_THREADS={wanted!r} is not a positive integer")
        torch.set_num_threads(int(wanted))
    elif (os.cpu_count() or 1) <= 2:
        torch.set_num_threads(1)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `ctp` console script and `python -m ctp`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        raise SystemExit(0 if argv else 2)
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    import warnings

    warnings.filterwarnings("ignore")
    try:
        _set_threads()
        if os.environ.get("CTP_KEEP_FREED_MEMORY", "1") != "0":
            from ctp.memory import keep_freed_memory

            keep_freed_memory()
        from ctp.provenance import git_commit

        git_commit()  # pin the commit of the code this process runs
        cmd = _parse(argv)
        if cmd is None:
            raise CTPError(f"unknown command {argv[0]!r}; run `ctp --help`")
        _HANDLERS[type(cmd)](cmd)
    except CTPError as err:
        print(f"ctp: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        print("ctp: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    except BrokenPipeError:
        # The reader (`ctp envs | head`) closed the pipe: stop quietly, as other tools do.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(0) from None
    except OSError as err:
        print(f"ctp: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None


USAGE = """usage: ctp COMMAND [options]

Consistency Trajectory Planning for offline model-based RL.

commands:
  data generate ENV_ID --out PATH   regenerate a D4RL Maze2D dataset
  data info PATH                    describe a dataset file (D4RL, Minari or ctp)
  envs                              list the known D4RL task ids
  train ENV_ID --dataset PATH --out RUN_DIR [--preset paper|cpu|demo|tiny]
  evaluate RUN_DIR [--episodes 150] [--sampler ctm|diffusion] [--steps S] ...
  demo                              generate, train, evaluate and race CTP against diffusion

`ctp COMMAND --help` describes each command's options."""
