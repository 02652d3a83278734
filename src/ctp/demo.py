"""`ctp demo`: the embedded default run on a 2-core CPU, start to finish.

1. regenerate a Maze2D U-Maze dataset (D4RL recipe);
2. train CTP with the `demo` preset (teacher, CTM student, inverse dynamics, critic);
3. evaluate CTP (1 step) on a few episodes;
4. time one decision of CTP (1 step) and of the diffusion baseline (20 Heun steps) on the same
   checkpoint and observations, side by side;
5. print the score, the latencies and where the picture and run folder are.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

ENV_ID = "maze2d-umaze-v1"


def run_demo(
    out: Path,
    *,
    episodes: int = 20,
    dataset_steps: int = 1_000_000,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """Run the demo into `out`; returns the summary that is also written to out/demo.json."""
    import dataclasses

    from ctp.config import preset
    from ctp.datagen.maze2d import generate_maze2d
    from ctp.envs.registry import get_task
    from ctp.eval.latency import measure_latency
    from ctp.eval.workflow import evaluate_run
    from ctp.planning.planner import Planner
    from ctp.provenance import provenance
    from ctp.training.checkpoint import write_json
    from ctp.training.train import train

    start = time.perf_counter()
    out = Path(out)
    dataset = out / f"{ENV_ID}-{dataset_steps}.hdf5"
    run_dir = out / "run"
    timings = {}

    print(f"[1/4] dataset: {dataset}")
    if not dataset.is_file():
        generate_maze2d(ENV_ID, dataset, steps=dataset_steps, seed=seed, progress=progress)
    timings["data_s"] = time.perf_counter() - start

    print(f"[2/4] training CTP (demo preset) into {run_dir}")
    cfg = preset("demo", ENV_ID)
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=seed))
    train(cfg, dataset, run_dir, progress=progress)
    timings["train_s"] = time.perf_counter() - start - timings["data_s"]

    print(f"[3/4] evaluating CTP (1 step) on {episodes} episodes")
    t0 = time.perf_counter()
    results, results_path, png = evaluate_run(
        run_dir,
        episodes=episodes,
        sampler="ctm",
        steps=1,
        num_envs=min(10, episodes),
        seed=seed,
        device="cpu",
        progress=progress,
    )
    timings["eval_s"] = time.perf_counter() - t0

    print("[4/4] decision latency, same checkpoint and observations (1 environment)")
    task = get_task(ENV_ID)
    env = task.make_env()
    obs = np.stack([env.reset(seed=seed + i)[0] for i in range(1)]).astype(np.float32)
    env.close()
    latency = {}
    for name, sampler, steps in (("ctp_1_step", "ctm", 1), ("diffusion_20_steps", "diffusion", 20)):
        planner = Planner.from_run(run_dir, device="cpu", sampler=sampler, steps=steps, seed=seed)
        latency[name] = measure_latency(planner, obs, warmup=3, repeats=20)
    ratio = latency["diffusion_20_steps"]["median_ms"] / latency["ctp_1_step"]["median_ms"]
    timings["total_s"] = time.perf_counter() - start

    summary = {
        "env": ENV_ID,
        "episodes": episodes,
        "normalized_score": results["normalized_score"],
        "success_rate": results["success_rate"],
        "latency": latency,
        "latency_ratio_diffusion20_over_ctp1": ratio,
        "timings_s": timings,
        "results": str(results_path),
        "picture": str(png) if png else None,
        "run_dir": str(run_dir),
        **provenance("cpu"),
    }
    write_json(out / "demo.json", summary)
    score = results["normalized_score"]
    ctp_ms = latency["ctp_1_step"]["median_ms"]
    dif_ms = latency["diffusion_20_steps"]["median_ms"]
    print()
    print(
        f"CTP (1 step) on {ENV_ID}: normalized score {score['mean']:.1f} ± {score['stderr']:.1f}"
        f" over {episodes} episodes, success {results['success_rate']:.0%}"
    )
    print(
        f"decision latency, {cfg.planner.candidates} candidates: CTP 1 step {ctp_ms:.1f} ms, "
        f"diffusion 20 steps {dif_ms:.1f} ms ({ratio:.1f}x)"
    )
    print(f"total time {timings['total_s'] / 60:.1f} min")
    print(f"picture: {png}")
    print(f"run folder: {run_dir}")
    print(f"summary: {out / 'demo.json'}")
    return summary
