"""A critic ensemble on top of a finished Maze2D checkpoint set, every other stage copied.

    python benchmarks/maze2d_critics.py --set <SET> --members 5 --pessimism 1

writes benchmarks/checkpoints/<SET>-critics5-pessimism1: SET's teacher, student, inverse
dynamics and normalisers byte for byte, and K critics (`heads.critic_ensemble`) fitted as SET's
one critic was (loss, returns, steps, learning rate, batch), from their own initialisations on
the same batches. The set's planner scores plans by mean_k V_k - beta * std_k V_k
(`planner.critic_pessimism`, ctp.planning.critic). Another --pessimism over the same members
copies the critics of a set that already trained them instead of fitting them again, so the
sets differ in beta alone. Resumable: re-run the same command.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import replace
from pathlib import Path

from maze2d import CHECKPOINTS

COPIED = ["teacher.safetensors", "student.safetensors", "inverse_dynamics.safetensors"]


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--set", required=True, help="a finished set under benchmarks/checkpoints/")
    parser.add_argument("--members", type=int, default=5, help="critics K (at least 2)")
    parser.add_argument(
        "--pessimism", type=float, default=1.0, help="beta of the planner's score (>= 0)"
    )
    parser.add_argument("--data-dir", type=Path, default=Path("data"))
    args = parser.parse_args()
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
