"""How far the sampled plans sit from the teacher's converged ODE solve: no rollout, seconds.

The student is distilled to reproduce the teacher's probability-flow ODE: from the same noise
x_T, CTP's plan G(x_T, T, eps) should land where a fine Heun solve of the teacher lands. For
each start state and candidate the same x_T goes to every setting (the planners draw it from
per-row seeds), so the gap is the distillation error alone, not the spread of the plans:

    gap = sqrt(mean over free states and dims of (x_setting - x_reference)^2)   (normalised units)

and `position_gap` the mean distance between the two plans' positions (the first two state
dims, unnormalised; Maze2D cells are 1 unit wide). The inpainted states (first, and the goal
where the run inpaints it) are equal by construction and left out.
"""

from __future__ import annotations

import numpy as np
import torch

from ctp.models import RunModels

Setting = tuple[str, int]
"""(sampler, steps): ("ctm", 1) is CTP with one jump, ("diffusion", 20) Heun with K = 20."""


def free_states(horizon: int, goal_inpainted: bool) -> slice:
    """The plan indices a sampler chooses: all but the first (and the last when inpainted)."""
    return slice(1, horizon - 1 if goal_inpainted else horizon)


def _plans(models: RunModels, setting: Setting, starts: np.ndarray, candidates: int, seed: int):
    from ctp.planning.planner import Planner

    sampler, steps = setting
    planner = Planner(models, sampler=sampler, steps=steps, candidates=candidates)
    seeds = [seed + i for i in range(len(starts))]
    return planner.plan(starts, seeds=seeds).candidates.clone()  # (E, N, H, D), normalised


def plan_gaps(
    models: RunModels,
    starts: np.ndarray,
    settings: list[Setting],
    *,
    reference: Setting = ("diffusion", 40),
    candidates: int = 8,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """{"<sampler>-<steps>": {"gap", "position_gap"}} of each setting against `reference`,
    over `starts` (E, obs_dim) raw states x `candidates` noise draws each."""
    cfg = models.config
    free = free_states(cfg.data.horizon, cfg.data.goal_inpainting)
    ref = _plans(models, reference, starts, candidates, seed)[:, :, free]  # (E, N, F, D)
    unnormalize = models.normalizers.states.unnormalize
    ref_q = unnormalize(ref.numpy())[..., :2]  # (E, N, F, 2)
    out = {}
    for setting in settings:
        x = _plans(models, setting, starts, candidates, seed)[:, :, free]  # (E, N, F, D)
        q = unnormalize(x.numpy())[..., :2]
        out[f"{setting[0]}-{setting[1]}"] = {
            "gap": float(torch.sqrt(((x - ref) ** 2).mean())),
            "position_gap": float(np.linalg.norm(q - ref_q, axis=-1).mean()),
        }
    return out
