"""One Maze2D checkpoint set trained with a longer teacher: the benchmark's preset and training
data (`benchmarks/maze2d.py`, `--paths`), only the teacher's step count changed.

The teacher's EMA weights are kept every `--snapshot-every` steps under the run's `snapshots/`
folder, so the plan check (`benchmarks/maze2d_plans.py --snapshots`) can follow how plan
quality grows with the teacher's budget. Resumable like `ctp train`: re-run the same command.

    python benchmarks/maze2d_scale.py --maze medium --teacher-steps 30000
    python benchmarks/maze2d_scale.py --maze medium --teacher-steps 30000 \
        --inverse-dynamics-steps 20000 --inverse-dynamics-relative 2
    python benchmarks/maze2d_scale.py --maze umaze --teacher-steps 10000 \
        --inverse-dynamics-steps 20000 --inverse-dynamics-noise 0.02 --student-steps 5000
    python benchmarks/maze2d_scale.py --maze umaze --teacher-steps 10000 \
        --inverse-dynamics-steps 20000 --inverse-dynamics-noise 0.02 --student-steps 1000 \
        --student-gan-start -1
    python benchmarks/maze2d_scale.py --maze large --teacher-steps 10000 \
        --inverse-dynamics-steps 20000 --inverse-dynamics-noise 0.05 --absorbing-end
    python benchmarks/maze2d_scale.py --maze large --teacher-steps 10000 \
        --inverse-dynamics-steps 20000 --inverse-dynamics-noise 0.05 --student-steps 1000 \
        --student-dsm-weight adaptive --critic-expectile 0.9
    python benchmarks/maze2d_scale.py --maze umaze --teacher-steps 10000 \
        --inverse-dynamics-steps 20000 --inverse-dynamics-noise 0.02 --student-steps 5000 \
        --student-dsm-weight adaptive --absorbing-end --critic-steps 50000 \
        --critic-from <the U-Maze headline set, whose student has 1000 steps>
    python benchmarks/maze2d_scale.py --maze large --teacher-steps 30000
    python benchmarks/maze2d_scale.py --maze large --teacher-steps 30000 \
        --inverse-dynamics-steps 20000 --inverse-dynamics-noise 0.05 --student-steps 1000 \
        --student-dsm-weight adaptive --absorbing-end --critic-steps 50000 \
        --heads-from <the Large set whose teacher has 10000 steps>
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from maze2d import CHECKPOINTS, DEFAULT_PATHS, MAZES, RUNS, run_config, run_name


def scaled_name(
    env_id: str,
    paths: str,
    teacher_steps: int,
    id_steps: int | None = None,
    relative: int = 0,
    noise: float = 0.0,
    target_dims: int = 0,
    id_seed: int | None = None,
    student_steps: int | None = None,
    absorbing_end: bool = False,
    student_variant: str = "",
    critic_variant: str = "",
) -> str:
    """The run folder of `paths` with a teacher of `teacher_steps` steps (and an inverse
    dynamics of `id_steps` steps, on `relative` position dims, trained with `noise` and seed
    `id_seed`, a student of `student_steps` steps, and a critic fitted to returns with an
    absorbing end, when given; `student_variant` and `critic_variant` are the suffixes of
    `student_suffix` and `critic_suffix`)."""
    name = f"{run_name(env_id, paths)}-teacher{teacher_steps}"
    if id_steps is not None:
        name += f"-id{id_steps}"
    if relative:
        name += f"-rel{relative}"
    if target_dims:
        name += f"-tgt{target_dims}"
    if noise:
        name += f"-idnoise{noise:g}"
    if id_seed is not None:
        name += f"-idseed{id_seed}"
    if student_steps is not None:
        name += f"-student{student_steps}{student_variant}"
    if absorbing_end:
        name += "-absorbing"
    return name + critic_variant


NAMED_CRITIC_STEPS = 5_000
"""The `cpu` preset's critic steps when the committed sets were trained, which their names
count from (now 50 000, docs/choices.md)."""


NAMED_TEACHER_STEPS = 10_000
"""The `cpu` preset's teacher steps when each maze's own set was trained (its folder has no
`-teacher<N>`); Large's preset trains 30 000 since (the task's `cpu_teacher_steps`)."""


def named_base(cfg):
    """The training a set's name counts from, unless it says otherwise (`-adaptivedsm`,
    `-dsm<lambda>`, `-absorbing`, `-critic<N>`): the student's DSM loss weighted by a fixed
    lambda_DSM of 1, returns that stop at each episode's end, and at the `cpu` preset a critic
    of NAMED_CRITIC_STEPS steps, as the `cpu` preset trained when the committed sets were made,
    so that the commands recorded in them re-make them."""
    critic = cfg.train.critic
    if cfg.preset == "cpu":
        critic = replace(critic, steps=NAMED_CRITIC_STEPS)
    return replace(
        cfg,
        ctm=replace(cfg.ctm, adaptive_dsm=False, lambda_dsm=1.0),
        data=replace(cfg.data, absorbing_end=False),
        train=replace(cfg.train, critic=critic),
    )


def critic_suffix(steps: int | None, expectile: float | None) -> str:
    """The run-name suffix of a critic fitted with other settings than the preset's:
    `-critic<steps>`, `-expectile<tau>`, in that order ("" for none)."""
    suffix = "" if steps is None else f"-critic{steps}"
    return suffix if expectile is None else suffix + f"-expectile{expectile:g}"


def student_suffix(
    gan_start: int | None,
    lr: float | None,
    inner: str | None,
    lambda_dsm: float | None = None,
    target_ema: float | None = None,
    adaptive_dsm: bool = False,
) -> str:
    """The run-name suffix of a student distilled with other CTM settings than the preset's:
    `-nogan` or `-gan<step>`, `-lr<lr>`, `-inner<online|ema>`, `-dsm<lambda>`, `-mu<ema>`,
    `-adaptivedsm`, in that order ("" for none)."""
    suffix = ""
    if gan_start is not None:
        suffix += "-nogan" if gan_start < 0 else f"-gan{gan_start}"
    if lr is not None:
        suffix += f"-lr{lr:g}"
    if inner is not None:
        suffix += f"-inner{inner}"
    if lambda_dsm is not None:
        suffix += f"-dsm{lambda_dsm:g}"
    if target_ema is not None:
        suffix += f"-mu{target_ema:g}"
    if adaptive_dsm:
        suffix += "-adaptivedsm"
    return suffix


def _reuse(source: Path, run_dir: Path, retrained: str) -> None:
    """Start run_dir from the finished stages of `source` other than `retrained` (same data
    and normalisers; no stage reads the inverse dynamics' or the student's weights). A
    retrained critic gets its normalisers fitted again: its returns' range may differ (the
    state and action statistics, fitted on the same data, come out the same)."""
    from ctp.models import STAGES

    run_dir.mkdir(parents=True, exist_ok=True)
    kept = [] if retrained == "critic" else ["normalizers.json"]
    _copy_missing(source, run_dir, kept + [f"{k}.safetensors" for k in STAGES if k != retrained])


def _copy_missing(source: Path, run_dir: Path, names: list[str]) -> None:
    """Copy each file `names` of `source` that `run_dir` does not hold yet."""
    import shutil

    for name in names:
        if not (run_dir / name).is_file():
            shutil.copy(source / name, run_dir / name)


def _differing(a, b, prefix: str = "") -> list[str]:
    """The dotted names of the fields where the frozen dataclasses `a` and `b` differ."""
    from dataclasses import fields, is_dataclass

    names = []
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if is_dataclass(x) and is_dataclass(y):
            names += _differing(x, y, f"{prefix}{f.name}.")
        elif x != y:
            names.append(prefix + f.name)
    return names


def _borrow_mismatch(
    critic_set: Path, source: Path, run_dir: Path, cfg, heads: tuple = ("critic",)
) -> str | None:
    """Why the `heads` (the critic, or also the inverse dynamics) of the set `critic_set`
    cannot stand in, in `run_dir`, for the ones `cfg` would fit beside the stages copied from
    `source`, in one line, or None when they can: trained as `cfg` trains apart from the
    student and the teacher's schedule (neither head reads either network, only the data's
    windows), on data with `source`'s state and action statistics, and `run_dir` holds no
    normalisers but `critic_set`'s."""
    import json

    from ctp.models import read_run_config

    files = ("config.json", "normalizers.json", *(f"{k}.safetensors" for k in heads))
    if not all((critic_set / name).is_file() for name in files):
        return f"{critic_set} is not a set with a trained {' and '.join(heads).replace('_', ' ')}"
    trained, _ = read_run_config(critic_set)
    networks = dict(student=trained.train.student, student_ema=trained.train.student_ema)
    networks |= dict(teacher=trained.train.teacher, teacher_ema=trained.train.teacher_ema)
    same_but_networks = replace(
        cfg, ctm=trained.ctm, train=replace(cfg.train, device=trained.train.device, **networks)
    )
    differing = _differing(same_but_networks, trained)
    if differing:
        return f"{critic_set} was trained with other {', '.join(differing)} than this run"
    theirs, ours = (json.loads((d / "normalizers.json").read_text()) for d in (critic_set, source))
    if any(theirs[k] != ours[k] for k in ("states", "actions")):
        return f"{critic_set} was trained on data with other state or action statistics"
    own, lent = run_dir / "normalizers.json", critic_set / "normalizers.json"
    if own.is_file() and own.read_bytes() != lent.read_bytes():
        mine = "critic" if heads == ("critic",) else "heads"
        return f"{run_dir} already holds normalisers fitted for its own {mine}"
    return None


def _teacher_set(preset: str, env_id: str, paths: str, teacher_steps: int) -> Path:
    """The run with `--teacher-steps` alone: the maze's own set (`benchmarks/maze2d.py`'s
    folder) at the steps it trained, NAMED_TEACHER_STEPS at the `cpu` preset."""
    own = run_config(preset, env_id, paths).train.teacher.steps
    if teacher_steps == (NAMED_TEACHER_STEPS if preset == "cpu" else own):
        return CHECKPOINTS / run_name(env_id, paths)
    return CHECKPOINTS / scaled_name(env_id, paths, teacher_steps)


def _snapshot(run_dir: Path) -> int:
    """Copy the EMA teacher of the last checkpoint to snapshots/teacher-<step>.safetensors."""
    from ctp.models import build_teacher, read_run_config
    from ctp.training.checkpoint import load_state, save_weights

    state = load_state(run_dir / "state" / "teacher.pt")
    cfg, meta = read_run_config(run_dir)
    teacher = build_teacher(cfg, int(meta["obs_dim"]))
    teacher.load_state_dict(state["stage"]["modules"]["ema"])
    step = int(state["step"])
    save_weights(run_dir / "snapshots" / f"teacher-{step}.safetensors", teacher)
    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--maze", choices=list(MAZES), required=True)
    parser.add_argument("--teacher-steps", type=int, required=True)
    parser.add_argument("--snapshot-every", type=int, default=5_000)
    parser.add_argument(
        "--inverse-dynamics-steps",
        type=int,
        help="also change the inverse dynamics' steps; the other stages are copied from the "
        "run with the same teacher steps (the preset's own set when --teacher-steps is the "
        "preset's), which must be trained",
    )
    parser.add_argument(
        "--inverse-dynamics-relative",
        type=int,
        default=0,
        help="heads.inverse_dynamics_relative (with --inverse-dynamics-steps): the leading "
        "position dims the inverse dynamics sees relative to s_k",
    )
    parser.add_argument(
        "--inverse-dynamics-target-dims",
        type=int,
        default=0,
        help="heads.inverse_dynamics_target_dims (with --inverse-dynamics-steps): the leading "
        "dims of s_{k+M} the inverse dynamics reads",
    )
    parser.add_argument(
        "--inverse-dynamics-noise",
        type=float,
        default=0.0,
        help="train.inverse_dynamics_noise (with --inverse-dynamics-steps; 0, the data's own "
        "targets, unless given, so that the commands recorded in the committed runs re-make "
        "them; the Maze2D presets' own default is the task table's, 0.02 or 0.05 per maze)",
    )
    parser.add_argument(
        "--inverse-dynamics-seed",
        type=int,
        default=None,
        help="train.inverse_dynamics_seed (with --inverse-dynamics-steps): retrain the inverse "
        "dynamics with another seed, the other stages still copied from the seed-0 set",
    )
    parser.add_argument(
        "--student-steps",
        type=int,
        help="retrain the CTM student alone for this many steps (with --inverse-dynamics-steps):"
        " teacher, inverse dynamics and critic are copied from the set the other options name,"
        " which must be trained",
    )
    parser.add_argument(
        "--student-gan-start",
        type=int,
        help="ctm.gan_start_step (with --student-steps): the student step the GAN phase starts "
        "at; -1 distills with the CTM and DSM losses alone",
    )
    parser.add_argument(
        "--student-lr", type=float, help="the student's learning rate (with --student-steps)"
    )
    parser.add_argument(
        "--student-target-inner",
        choices=["online", "ema"],
        help="ctm.target_inner (with --student-steps): the weights of the target's inner jump",
    )
    parser.add_argument(
        "--student-lambda-dsm",
        type=float,
        help="ctm.lambda_dsm (with --student-steps): the DSM loss's weight (0 leaves it out)",
    )
    parser.add_argument(
        "--student-target-ema",
        type=float,
        help="ctm.target_ema (with --student-steps): mu, the CTM target's EMA decay",
    )
    parser.add_argument(
        "--student-dsm-weight",
        choices=["fixed", "adaptive"],
        help="ctm.adaptive_dsm (with --student-steps): lambda_DSM fixed (the presets' default), or "
        "times the ratio of the CTM and DSM losses' gradient norms at the last layer (the CTM "
        "reference's rule)",
    )
    parser.add_argument(
        "--absorbing-end",
        action="store_true",
        help="retrain the critic alone on returns with an absorbing end (data.absorbing_end; "
        "with --inverse-dynamics-steps): the other stages are copied from the set the other "
        "options name (with --student-steps, that student's set), which must be trained",
    )
    parser.add_argument(
        "--critic-steps",
        type=int,
        help="retrain the critic alone for this many steps, as --absorbing-end does",
    )
    parser.add_argument(
        "--critic-expectile",
        type=float,
        help="train.critic_expectile: retrain the critic alone, as --absorbing-end does, with "
        "an expectile loss of this tau in (0, 1) (0.5 is the presets' MSE)",
    )
    parser.add_argument(
        "--critic-from",
        metavar="SET",
        help="with --absorbing-end or --critic-*: copy the critic of the finished set SET "
        "(under benchmarks/checkpoints/) instead of fitting it again, when SET trained it with "
        "this run's settings on the same data (its teacher's and student's may differ); for a "
        "retrained student or a longer teacher, this keeps the critic the set it is compared "
        "with has",
    )
    parser.add_argument(
        "--heads-from",
        metavar="SET",
        help="with --student-steps: copy the inverse dynamics and the critic of the finished set "
        "SET (under benchmarks/checkpoints/) when SET trained them with this run's settings on "
        "the same data, and distil the student from the teacher of the run with --teacher-steps "
        "alone (its teacher trained; the rest of that run may be unfinished); for a longer "
        "teacher, this keeps the heads of the set it is compared with, byte for byte",
    )
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--paths", choices=list(RUNS), default=DEFAULT_PATHS)
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    args = parser.parse_args()
    if args.teacher_steps < 1 or args.snapshot_every < 1:
        parser.error("--teacher-steps and --snapshot-every must be positive")

    from ctp.datagen.maze2d import generate_maze2d
    from ctp.training.train import train

    env_id = MAZES[args.maze]
    cfg = named_base(run_config(args.preset, env_id, args.paths))
    teacher = replace(cfg.train.teacher, steps=args.teacher_steps)
    cfg = replace(cfg, train=replace(cfg.train, teacher=teacher))
    id_steps = args.inverse_dynamics_steps
    relative, noise = args.inverse_dynamics_relative, args.inverse_dynamics_noise
    target_dims, id_seed = args.inverse_dynamics_target_dims, args.inverse_dynamics_seed
    if id_steps is None and (relative or noise or target_dims or id_seed is not None):
        parser.error("the other --inverse-dynamics-* options need --inverse-dynamics-steps")
    if id_steps is not None:
        inverse_dynamics = replace(cfg.train.inverse_dynamics, steps=id_steps)
        train_cfg = replace(
            cfg.train,
            inverse_dynamics=inverse_dynamics,
            inverse_dynamics_noise=noise,
            inverse_dynamics_seed=id_seed,
        )
        heads = replace(
            cfg.heads, inverse_dynamics_relative=relative, inverse_dynamics_target_dims=target_dims
        )
        cfg = replace(cfg, train=train_cfg, heads=heads)
    student_steps = args.student_steps
    if student_steps is not None:
        if id_steps is None or student_steps < 1:
            parser.error("--student-steps must be positive and needs --inverse-dynamics-steps")
        student = replace(cfg.train.student, steps=student_steps)
        if args.student_lr is not None:
            if args.student_lr <= 0:
                parser.error(f"--student-lr {args.student_lr:g} must be positive")
            student = replace(student, lr=args.student_lr)
        ctm = cfg.ctm
        if args.student_gan_start is not None:
            ctm = replace(ctm, gan_start_step=args.student_gan_start)
        if args.student_target_inner is not None:
            ctm = replace(ctm, target_inner=args.student_target_inner)
        if args.student_lambda_dsm is not None:
            if args.student_lambda_dsm < 0:
                parser.error(f"--student-lambda-dsm {args.student_lambda_dsm:g} must be >= 0")
            ctm = replace(ctm, lambda_dsm=args.student_lambda_dsm)
        if args.student_target_ema is not None:
            try:
                ctm = replace(ctm, target_ema=args.student_target_ema)
            except ValueError as err:
                parser.error(f"--student-target-ema: {err}")
        if args.student_dsm_weight is not None:
            ctm = replace(ctm, adaptive_dsm=args.student_dsm_weight == "adaptive")
        cfg = replace(cfg, ctm=ctm, train=replace(cfg.train, student=student))
    options = (args.student_gan_start, args.student_lr, args.student_target_inner)
    options += (args.student_lambda_dsm, args.student_target_ema, args.student_dsm_weight)
    if student_steps is None and any(o is not None for o in options):
        parser.error("the other --student-* options need --student-steps")
    # A retrained student's name says when its DSM weight is adaptive, whatever the preset's
    # default, so that a name always tells the two apart.
    variant = "" if student_steps is None else student_suffix(*options[:5], cfg.ctm.adaptive_dsm)
    refit_critic = args.absorbing_end or args.critic_steps is not None
    refit_critic = refit_critic or args.critic_expectile is not None
    if refit_critic and id_steps is None:
        parser.error("--absorbing-end and --critic-* need --inverse-dynamics-steps")
    if args.critic_from is not None and not refit_critic:
        parser.error("--critic-from needs --absorbing-end or --critic-*")
    if args.absorbing_end:
        cfg = replace(cfg, data=replace(cfg.data, absorbing_end=True))
    critic = cfg.train.critic
    if args.critic_steps is not None:
        if args.critic_steps < 1:
            parser.error(f"--critic-steps {args.critic_steps} must be positive")
        critic = replace(critic, steps=args.critic_steps)
    train_cfg = replace(cfg.train, critic=critic)
    if args.critic_expectile is not None:
        try:
            train_cfg = replace(train_cfg, critic_expectile=args.critic_expectile)
        except ValueError as err:
            parser.error(f"--critic-expectile: {err}")
    cfg = replace(cfg, train=train_cfg)
    critic_variant = critic_suffix(args.critic_steps, args.critic_expectile)
    dataset = args.data_dir / f"{env_id}.hdf5"
    if not dataset.is_file():
        generate_maze2d(env_id, dataset, seed=0, progress=True)
    id_options = (id_steps, relative, noise, target_dims, id_seed)
    name = scaled_name(
        env_id,
        args.paths,
        args.teacher_steps,
        *id_options,
        student_steps,
        args.absorbing_end,
        variant,
        critic_variant,
    )
    run_dir = CHECKPOINTS / name
    alone = "critic" if refit_critic else "student" if student_steps is not None else None
    if args.heads_from is not None:
        if student_steps is None:
            parser.error("--heads-from needs --student-steps")
        if args.critic_from is not None:
            parser.error("--heads-from copies the critic too: leave out --critic-from")
        teacher_set = _teacher_set(args.preset, env_id, args.paths, args.teacher_steps)
        if not all(
            (teacher_set / f).is_file() for f in ("teacher.safetensors", "normalizers.json")
        ):
            parser.error(f"--heads-from: {teacher_set} has no trained teacher: run it first")
        heads_set = CHECKPOINTS / args.heads_from
        heads = ("inverse_dynamics", "critic")
        why_not = _borrow_mismatch(heads_set, teacher_set, run_dir, cfg, heads)
        if why_not is not None:
            parser.error(f"--heads-from: {why_not}")
        run_dir.mkdir(parents=True, exist_ok=True)
        _copy_missing(teacher_set, run_dir, ["teacher.safetensors"])
        _copy_missing(
            heads_set, run_dir, ["normalizers.json", *(f"{k}.safetensors" for k in heads)]
        )
    elif alone is not None:
        # A refitted critic sits on the set the other options name, a retrained student's too.
        student_set = (student_steps, False, variant) if alone == "critic" else ()
        source = CHECKPOINTS / scaled_name(
            env_id, args.paths, args.teacher_steps, *id_options, *student_set
        )
        from ctp.models import STAGES

        if not all((source / f"{k}.safetensors").is_file() for k in STAGES if k != alone):
            flag = "--student-steps" if alone == "student" else "--absorbing-end and --critic-*"
            parser.error(f"{source} is not trained: run without {flag} first")
        critic_set = None if args.critic_from is None else CHECKPOINTS / args.critic_from
        if critic_set is not None:
            why_not = _borrow_mismatch(critic_set, source, run_dir, cfg)
            if why_not is not None:
                parser.error(f"--critic-from: {why_not}")
        _reuse(source, run_dir, retrained=alone)
        if critic_set is not None:
            _copy_missing(critic_set, run_dir, ["normalizers.json", "critic.safetensors"])
    elif id_steps is not None:
        source = _teacher_set(args.preset, env_id, args.paths, args.teacher_steps)
        if not (source / "critic.safetensors").is_file():
            parser.error(f"{source} is not trained: run without --inverse-dynamics-steps first")
        _reuse(source, run_dir, retrained="inverse_dynamics")
    while not (run_dir / "teacher.safetensors").is_file():
        train(cfg, dataset, run_dir, stages=["teacher"], stop_after=args.snapshot_every)
        print(f"{run_dir.name}: teacher snapshot at step {_snapshot(run_dir)}", flush=True)
    train(cfg, dataset, run_dir)
    print(f"{run_dir.name}: trained", flush=True)


if __name__ == "__main__":
    main()
