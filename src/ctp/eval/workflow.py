"""`evaluate_run`: a run folder -> planner -> rollouts -> results JSON (+ Maze2D picture).

Under torchrun (WORLD_SIZE = K > 1) the K processes share the episodes: rank r runs episodes
r, r + K, r + 2K, ...; the per-episode records are gathered and merged in episode order, and
rank 0 alone writes the files. With the planner's per-episode noise seeds (ctp.eval.rollout)
the per-episode returns and scores equal those of a single-process run with the same seed.

Every process saves its finished episodes after each batch in `<out>.partial/`
(ctp.eval.resume); `resume=True` runs only the episodes the parts there have not finished, with
any number of processes, and merges them. Without `resume` an existing `<out>.partial/` is an
error, so that no finished episodes are thrown away unasked.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from ctp import distributed
from ctp.envs.registry import get_task
from ctp.errors import CTPError
from ctp.eval.metrics import results_dict
from ctp.eval.resume import Progress, evaluation_key, joined, partial_dir, session_wall_seconds
from ctp.eval.rollout import EvalRun, evaluate, merge_runs
from ctp.models import read_run_config, resolve_device
from ctp.planning.planner import Planner
from ctp.training.checkpoint import write_json


def evaluate_run(
    run_dir: str | Path,
    *,
    episodes: int = 150,
    sampler: str = "ctm",
    steps: int | None = None,
    candidates: int | None = None,
    schedule: str | None = None,
    pessimism: float | None = None,
    num_envs: int = 10,
    seed: int = 0,
    goal_inpainting: bool = False,
    device: str = "auto",
    amp: bool | None = None,
    compile: bool = False,
    workers: int = 1,
    out: str | Path | None = None,
    plot: bool = True,
    progress: bool = True,
    extra: dict | None = None,
    resume: bool = False,
) -> tuple[dict, Path, Path | None]:
    """Evaluate a trained run; returns (results, results path, picture path or None).

    With K > 1 processes (see module docstring) every rank returns the merged results and the
    results path, which only rank 0 writes; the picture (episode 0's recording, run by rank 0)
    is drawn and returned by rank 0 alone. `num_envs` environments run at a time in each process.
    `amp`: the planner's bf16 autocast (None: on CUDA only; ctp.planning.planner). `compile`:
    torch.compile the planner's denoiser (the first decisions wait for the compiler).
    `workers`: the planner's parallel candidate chunks on the CPU (ctp.planning.planner).
    `pessimism`: beta of a critic ensemble's score (None: the run's planner config).
    `resume`: go on from the parts in `<out>.partial/` (module docstring).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CTPError(f"run folder {run_dir} does not exist")
    cfg, meta = read_run_config(run_dir)
    rank_device, created = distributed.setup(resolve_device(device))
    try:
        K, rank = distributed.world_size(), distributed.rank()
        if K > 1 and episodes < K:
            raise CTPError(f"episodes={episodes} is fewer than the {K} evaluation processes")
        planner = Planner.from_run(
            run_dir,
            device=str(rank_device),
            sampler=sampler,
            steps=steps,
            candidates=candidates,
            schedule=schedule,
            pessimism=pessimism,
            seed=seed,
            amp=amp,
            compile=compile,
            workers=workers,
        )
        out = Path(out) if out is not None else run_dir / f"eval-{sampler}-{planner.steps}.json"
        goals = goal_inpainting or cfg.data.goal_inpainting
        key = evaluation_key(
            run_dir, planner, cfg.env_id, episodes=episodes, seed=seed, goal_inpainting=goals
        )
        session = distributed.gather_objects(f"{time.time_ns()}-{os.getpid()}")[0]
        saver = Progress(out, key, planner.device, session, rank)
        if not resume and partial_dir(out).exists():
            raise CTPError(
                f"{partial_dir(out)} holds the parts of an unfinished evaluation: pass --resume "
                "to go on with it, or delete the folder to start again"
            )
        earlier = saver.earlier() if resume else []
        distributed.barrier()  # every rank has read the earlier parts before any writes its own
        done = {i for part, _ in earlier for i in part.episodes}
        mine = [i for i in range(episodes) if i not in done][rank::K]
        png: Path | None = None

        def on_batch(so_far: EvalRun) -> None:
            """Draw episode 0's picture once it has finished; save this process's progress."""
            nonlocal png
            if plot and png is None and so_far.recordings and cfg.env_id.startswith("maze2d"):
                from ctp.eval.plots import plot_maze2d

                png = plot_maze2d(so_far.recordings[0], cfg.env_id, out.with_suffix(".png"))
            saver.save(so_far)

        run = EvalRun(cfg.env_id, get_task(cfg.env_id).score_mode, num_envs, seed, goals)
        if mine:
            run = evaluate(
                planner,
                cfg.env_id,
                episodes=episodes,
                num_envs=num_envs,
                seed=seed,
                progress=progress and rank == 0,
                record=1 if plot and 0 in mine else 0,
                goal_inpainting=goals,
                episode_ids=mine if len(mine) < episodes else None,
                on_batch=on_batch,
            )
        now = distributed.gather_objects((run, saver.info | saver.tally(run)))
        is_main = distributed.is_main()
    finally:
        if created:
            distributed.shutdown()
    shards = [r for r, _ in [*earlier, *now] if r.episodes]
    run = shards[0] if len(shards) == 1 else merge_runs(shards)
    run.wall_seconds = session_wall_seconds([info for _, info in [*earlier, *now]])
    results = results_dict(
        run,
        planner,
        cfg.env_id,
        episodes,
        seed,
        {
            "run_dir": str(run_dir),
            "schedule": planner.schedule,
            "training_paths": cfg.data.paths,
            **({"processes": K} if K > 1 else {}),
            # Data that is not a real D4RL dataset says so in every result trained on it.
            **({"note": meta["dataset_note"]} if meta.get("dataset_note") else {}),
            **(extra or {}),
        },
    )
    if earlier:  # a resumed evaluation: each part's provenance, and all of them at the top
        parts = [info for _, info in [*earlier, *now] if info["episodes"]]
        results["parts"] = parts
        for field in ("git_commit", "device", "command"):
            results[field] = joined([part[field] for part in parts])
    if not is_main:
        return results, out, png
    write_json(out, results)
    saver.remove()
    return results, out, png
