"""The generic stage loop: steps, progress bar, metrics, periodic atomic checkpoints, resume, NaN stop."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ctp.errors import CTPError
from ctp.training.checkpoint import load_state, save_state, save_weights


def run_stage(
    stage,
    run_dir: Path,
    *,
    total_steps: int,
    checkpoint_every: int,
    log_every: int,
    progress: bool = True,
    stop_after: int | None = None,
) -> None:
    """Train `stage` to `total_steps`, resuming from run_dir/state/<name>.pt when present.

    `stop_after` ends the call early after that many steps (for tests and time-boxed runs); the
    state is checkpointed so the next call resumes. The final weights are written only when the
    stage reaches `total_steps`.
    """
    from tqdm import tqdm

    state_path = run_dir / "state" / f"{stage.name}.pt"
    start = 0
    if state_path.is_file():
        state = load_state(state_path)
        stage.load_state_dict(state["stage"])
        start = int(state["step"])
    end = total_steps if stop_after is None else min(total_steps, start + stop_after)

    def checkpoint(step: int) -> None:
        save_state(state_path, {"step": step, "stage": stage.state_dict()})

    bar = tqdm(
        total=total_steps, initial=start, desc=stage.name, disable=not progress, dynamic_ncols=True
    )
    with open(run_dir / "metrics.jsonl", "a") as log, bar:
        for step in range(start, end):
            metrics = stage.step(step)
            bad = [k for k, v in metrics.items() if not math.isfinite(v)]
            if bad:
                raise CTPError(
                    f"{stage.name} training stopped: {bad[0]} became {metrics[bad[0]]} at step "
                    f"{step}; the last good checkpoint is kept in {state_path}"
                )
            if (step + 1) % log_every == 0 or step + 1 == end:
                log.write(json.dumps({"stage": stage.name, "step": step + 1, **metrics}) + "\n")
                log.flush()
                bar.set_postfix(loss=f"{metrics.get('loss', next(iter(metrics.values()))):.4g}")
            bar.update(1)
            if (step + 1) % checkpoint_every == 0 and step + 1 < end:
                checkpoint(step + 1)
    if end < total_steps:
        checkpoint(end)
        return
    save_weights(run_dir / f"{stage.name}.safetensors", stage.final_module())
    checkpoint(end)
