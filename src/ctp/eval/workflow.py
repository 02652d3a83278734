"""`evaluate_run`: a run folder -> planner -> rollouts -> results JSON (+ Maze2D picture).

Under torchrun (WORLD_SIZE = K > 1) the K processes share the episodes: rank r runs episodes
r, r + K, r + 2K, ...; the per-episode records are gathered and merged in episode order, and
rank 0 alone writes the files. With the planner's per-episode noise seeds (ctp.eval.rollout)
the per-episode returns and scores equal those of a single-process run with the same seed.
"""

from __future__ import annotations

from pathlib import Path

from ctp import distributed
from ctp.errors import CTPError
from ctp.eval.metrics import results_dict
from ctp.eval.rollout import evaluate, merge_runs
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
    num_envs: int = 10,
    seed: int = 0,
    goal_inpainting: bool = False,
    device: str = "auto",
    amp: bool | None = None,
    compile: bool = False,
    out: str | Path | None = None,
    plot: bool = True,
    progress: bool = True,
    extra: dict | None = None,
) -> tuple[dict, Path, Path | None]:
    """Evaluate a trained run; returns (results, results path, picture path or None).

    With K > 1 processes (see module docstring) every rank returns the merged results and the
    results path, which only rank 0 writes; the picture (episode 0's recording, run by rank 0)
    is drawn and returned by rank 0 alone. `num_envs` environments run at a time in each process.
    `amp`: the planner's bf16 autocast (None: on CUDA only; ctp.planning.planner). `compile`:
    torch.compile the planner's denoiser (the first decisions wait for the compiler).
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
            seed=seed,
            amp=amp,
            compile=compile,
        )
        run = evaluate(
            planner,
            cfg.env_id,
            episodes=episodes,
            num_envs=num_envs,
            seed=seed,
            progress=progress and rank == 0,
            record=1 if plot else 0,
            goal_inpainting=goal_inpainting or cfg.data.goal_inpainting,
            episode_ids=list(range(rank, episodes, K)) if K > 1 else None,
        )
        if K > 1:
            run = merge_runs(distributed.gather_objects(run))
        is_main = distributed.is_main()
    finally:
        if created:
            distributed.shutdown()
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
    out = Path(out) if out is not None else run_dir / f"eval-{sampler}-{planner.steps}.json"
    png = None
    if not is_main:
        return results, out, png
    write_json(out, results)
    if plot and run.recordings and cfg.env_id.startswith("maze2d"):
        from ctp.eval.plots import plot_maze2d

        png = plot_maze2d(run.recordings[0], cfg.env_id, out.with_suffix(".png"))
    return results, out, png
