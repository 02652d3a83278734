"""CTM sampling (paper eq. for x_{t_n}): deterministic jumps x_{t_n} = G(x_{t_{n+1}}, t_{n+1}, t_n).

No noise is re-injected between jumps (unlike multistep consistency models).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from ctp.conditioning import Condition, inpaint
from ctp.consistency.precond import CTMPrecond
from ctp.diffusion.sampler import karras_sigmas, uniform_sigmas

Schedule = Literal["karras", "uniform"]


def ctm_times(steps: int, schedule: Schedule, *, sigma_min: float, sigma_max: float, rho: float):
    """steps + 1 descending times from t_N = sigma_max to t_0 = sigma_min."""
    if schedule == "karras":
        return karras_sigmas(steps + 1, sigma_min, sigma_max, rho)
    return uniform_sigmas(steps + 1, sigma_min, sigma_max)


def ctm_sample(
    student: CTMPrecond,
    x_T: Tensor,
    times: Tensor,
    cond: Condition | None = None,
    *,
    clip: bool = False,
) -> Tensor:
    """Jump along `times` (steps + 1,) from x_T (B, H, D); costs `steps` network evaluations."""
    x = x_T
    B = x.shape[0]
    for i in range(len(times) - 1):
        t = torch.full((B,), float(times[i]), device=x.device)
        s = torch.full((B,), float(times[i + 1]), device=x.device)
        x = student(x, t, s, cond)
        if clip:
            x = inpaint(x.clamp(-1, 1), cond)
    return x
