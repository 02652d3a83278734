"""The generic stage loop: steps, progress bar, metrics, periodic atomic checkpoints, resume, NaN stop.

Under torchrun every rank runs this loop in lock-step: metrics are averaged over ranks (so every
rank sees the same NaN and the same time-out and takes the same branch), and only rank 0 writes
metrics.jsonl, checkpoints and weights while the others wait at a barrier.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from pathlib import Path

import torch

from ctp import distributed
from ctp.errors import CTPError
from ctp.training.checkpoint import load_state, save_state, save_weights


def _over_ranks(
    metrics: dict[str, float], out_of_time: bool, device: torch.device
) -> tuple[dict[str, float], bool]:
    """Metrics averaged over ranks, and whether any rank ran out of time (one all-reduce)."""
    if distributed.world_size() == 1:
        return metrics, out_of_time
    values = torch.tensor([*metrics.values(), float(out_of_time)], dtype=torch.float64)
    values = distributed.all_reduce_mean(values.to(device)).tolist()
    return dict(zip(metrics, values[:-1], strict=True)), values[-1] > 0


def run_stage(
    stage,
    run_dir: Path,
    *,
    total_steps: int,
    checkpoint_every: int,
    log_every: int,
    progress: bool = True,
    stop_after: int | None = None,
    time_limit_s: float | None = None,
) -> None:
    """Train `stage` to `total_steps`, resuming from run_dir/state/<name>.pt when present.

    `stop_after` ends the call early after that many steps and `time_limit_s` after the step
    that crosses that many wall-clock seconds (for tests and time-boxed runs); the state is
    checkpointed so the next call resumes. The final weights are written only when the stage
    reaches `total_steps`. Every `log_every` steps one line goes to metrics.jsonl with each
    metric's mean over the steps since the previous line that returned it (a stage may return
    other metrics on other steps, as the student does on its discriminator steps).
    """
    from tqdm import tqdm

    main = distributed.is_main()
    state_path = run_dir / "state" / f"{stage.name}.pt"
    start = 0
    if state_path.is_file():
        state = load_state(state_path)
        stage.load_state_dict(state["stage"])
        start = int(state["step"])
    end = total_steps if stop_after is None else min(total_steps, start + stop_after)
    began = time.monotonic()
    deadline = None if time_limit_s is None else began + time_limit_s

    def checkpoint(step: int) -> None:
        state = {"step": step, "stage": stage.state_dict()}  # every rank: gathers RNG states
        if main:
            save_state(state_path, state)
        distributed.barrier()

    bar = tqdm(
        total=total_steps,
        initial=start,
        desc=stage.name,
        disable=not (progress and main),
        dynamic_ncols=True,
    )
    done = start
    with contextlib.ExitStack() as stack:
        stack.enter_context(bar)
        log = stack.enter_context(open(run_dir / "metrics.jsonl", "a")) if main else None
        window: dict[str, list[float]] = {}  # metric -> its values since the last line
        for step in range(start, end):
            metrics = stage.step(step)
            out_of_time = deadline is not None and time.monotonic() >= deadline
            metrics, out_of_time = _over_ranks(metrics, out_of_time, stage.device)
            bad = [k for k, v in metrics.items() if not math.isfinite(v)]
            if bad:
                raise CTPError(
                    f"{stage.name} training stopped: {bad[0]} became {metrics[bad[0]]} at step "
                    f"{step}; the last good checkpoint is kept in {state_path}"
                )
            done = step + 1
            for name, value in metrics.items():
                window.setdefault(name, []).append(value)
            if done % log_every == 0 or done == end or out_of_time:
                if log is not None:
                    seconds = round(time.monotonic() - began, 3)  # since this call began
                    means = {name: sum(values) / len(values) for name, values in window.items()}
                    line = {"stage": stage.name, "step": done, **means, "seconds": seconds}
                    log.write(json.dumps(line) + "\n")
                    log.flush()
                    bar.set_postfix(loss=f"{means.get('loss', next(iter(means.values()))):.4g}")
                window.clear()  # on every rank, so the ranks that write nothing keep nothing
            bar.update(1)
            if out_of_time:
                break
            if done % checkpoint_every == 0 and done < end:
                checkpoint(done)
    if done < total_steps:
        checkpoint(done)
        return
    if main:
        save_weights(run_dir / f"{stage.name}.safetensors", stage.final_module())
    checkpoint(done)
