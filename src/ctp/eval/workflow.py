"""`evaluate_run`: a run folder -> planner -> rollouts -> results JSON (+ Maze2D picture)."""

from __future__ import annotations

from pathlib import Path

from ctp.errors import CTPError
from ctp.eval.metrics import results_dict
from ctp.eval.rollout import evaluate
from ctp.models import read_run_config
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
    out: str | Path | None = None,
    plot: bool = True,
    progress: bool = True,
    extra: dict | None = None,
) -> tuple[dict, Path, Path | None]:
    """Evaluate a trained run; returns (results, results path, picture path or None)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CTPError(f"run folder {run_dir} does not exist")
    cfg, meta = read_run_config(run_dir)
    planner = Planner.from_run(
        run_dir,
        device=device,
        sampler=sampler,
        steps=steps,
        candidates=candidates,
        schedule=schedule,
        seed=seed,
    )
    run = evaluate(
        planner,
        cfg.env_id,
        episodes=episodes,
        num_envs=num_envs,
        seed=seed,
        progress=progress,
        record=1 if plot else 0,
        goal_inpainting=goal_inpainting or cfg.data.goal_inpainting,
    )
    results = results_dict(
        run,
        planner,
        cfg.env_id,
        episodes,
        seed,
        {
            "run_dir": str(run_dir),
            "schedule": planner.schedule,
            # Data that is not a real D4RL dataset says so in every result trained on it.
            **({"note": meta["dataset_note"]} if meta.get("dataset_note") else {}),
            **(extra or {}),
        },
    )
    out = Path(out) if out is not None else run_dir / f"eval-{sampler}-{planner.steps}.json"
    write_json(out, results)
    png = None
    if plot and run.recordings and cfg.env_id.startswith("maze2d"):
        from ctp.eval.plots import plot_maze2d

        png = plot_maze2d(run.recordings[0], cfg.env_id, out.with_suffix(".png"))
    return results, out, png
