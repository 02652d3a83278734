"""Wall-clock cost of planning: whole decisions (one planner, or several interleaved), and the
parts of one decision.

A decision with NFE denoiser evaluations costs about NFE * t_D + t_S, where t_D is one denoiser
evaluation on the E * N candidate batch and t_S the selection (critic on E * N plans, argmax,
inverse dynamics on the E chosen ones). `component_costs` measures both; c = t_S / t_D is the
ratio the benchmark's latency model uses.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ctp.conditioning import Condition
from ctp.errors import CTPError
from ctp.eval.metrics import latency_summary_ms, median
from ctp.planning.critic import selection_values


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn: Callable[[], object], device: torch.device, warmup: int, repeats: int) -> list[float]:
    """Seconds of `repeats` calls of fn after `warmup` untimed ones, synchronised around each."""
    if warmup < 0 or repeats < 1:
        raise CTPError(f"need warmup >= 0 and repeats >= 1, got warmup={warmup}, repeats={repeats}")
    for _ in range(warmup):
        fn()
    seconds = []
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        seconds.append(time.perf_counter() - start)
    return seconds


def measure_latency(
    planner: Any,
    observations: np.ndarray,
    *,
    goals: np.ndarray | None = None,
    warmup: int = 3,
    repeats: int = 20,
) -> dict[str, Any]:
    """Time `planner.plan(observations, goals)` for observations (E, obs_dim) and optional goal
    states (E, obs_dim), as a goal-inpainted run plans.

    Returns median_ms, p90_ms and mean_ms over `repeats` decisions after `warmup` ones, with
    the planner's sampler, steps, nfe_per_decision, candidates and the batch size E.
    """
    one = race_latencies(
        {"planner": planner}, observations, goals=goals, warmup=warmup, repeats=repeats
    )
    return one["planner"]


def race_latencies(
    planners: dict[str, Any],
    observations: np.ndarray,
    *,
    goals: np.ndarray | None = None,
    warmup: int = 3,
    repeats: int = 20,
) -> dict[str, dict[str, Any]]:
    """`measure_latency` for several planners, interleaved: each of `repeats` rounds times one
    decision of every planner in turn, so a drift of the machine's speed (a shared host, clock
    changes) reaches every planner alike and their ratios stay fair. Returns {name: the same
    summary as measure_latency}."""
    if warmup < 0 or repeats < 1:
        raise CTPError(f"need warmup >= 0 and repeats >= 1, got warmup={warmup}, repeats={repeats}")
    obs = np.asarray(observations, dtype=np.float32)
    if obs.ndim != 2:
        raise CTPError(f"observations must have shape (E, obs_dim), got {obs.shape}")
    seconds: dict[str, list[float]] = {name: [] for name in planners}
    for _ in range(warmup):
        for planner in planners.values():
            planner.plan(obs, goals)
    for _ in range(repeats):
        for name, planner in planners.items():
            seconds[name] += _time(
                lambda planner=planner: planner.plan(obs, goals), torch.device(planner.device), 0, 1
            )
    out = {}
    for name, planner in planners.items():
        summary = latency_summary_ms(seconds[name])
        out[name] = {
            "sampler": planner.sampler,
            "steps": int(planner.steps),
            "nfe_per_decision": int(planner.nfe_per_decision),
            "candidates": int(planner.candidates),
            "envs": int(obs.shape[0]),
            "goals": goals is not None,
            "repeats": repeats,
            "interleaved": len(planners) > 1,
            "median_ms": summary["median"],
            "p90_ms": summary["p90"],
            "mean_ms": summary["mean"],
        }
        if len(planners) > 1:  # round i of every planner ran back to back: ratios pair by round
            out[name]["round_ms"] = [1000.0 * t for t in seconds[name]]
    return out


def round_ratios(race: dict[str, dict[str, Any]], over: str, under: str) -> dict[str, float]:
    """Quartiles of the per-round ratio race[over] / race[under] of an interleaved race
    (`race_latencies` with several planners): how far the host's drift moves the ratio."""
    a, b = race[over].get("round_ms"), race[under].get("round_ms")
    if a is None or b is None:
        raise CTPError(f"{over!r} and {under!r} were not timed in interleaved rounds")
    q25, q50, q75 = np.percentile(np.asarray(a) / np.asarray(b), [25, 50, 75])
    return {"q25": float(q25), "median": float(q50), "q75": float(q75)}


@torch.inference_mode()
def component_costs(
    planner: Any, E: int, *, warmup: int = 3, repeats: int = 20, seed: int = 0
) -> dict[str, Any]:
    """Median time of one denoiser evaluation and of the selection, on an E * N plan batch.

    The denoiser is the planner's own, compiled when the planner compiles it and split into
    its worker chunks when it has several (the CTM student's jump t_N -> epsilon, or one
    teacher evaluation at sigma_max). Selection is what the planner
    does after sampling: the critic on all E * N plans (E * N, H, obs_dim), the argmax per
    environment and the inverse dynamics on the E chosen plans. Returns denoiser_ms,
    critic_invdyn_ms and c = critic_invdyn / denoiser.
    """
    if E < 1:
        raise CTPError(f"E must be at least 1, got {E}")
    m, cfg, device = planner.models, planner.cfg, torch.device(planner.device)
    N, H, D = int(planner.candidates), cfg.data.horizon, m.obs_dim
    g = torch.Generator().manual_seed(seed)
    x = (2 * torch.rand((E * N, H, D), generator=g) - 1).to(device)  # (E * N, H, D)
    cond = Condition(x[:, 0].clone())
    sigma_max = torch.full((E * N,), cfg.edm.sigma_max, device=device)
    sigma_min = torch.full((E * N,), cfg.edm.sigma_min, device=device)

    net = planner.denoiser  # the module the planner calls (compiled when it compiles)
    if planner.sampler == "ctm":

        def one(x: torch.Tensor, cond: Condition) -> torch.Tensor:
            B = x.shape[0]
            return net(x, sigma_max[:B], sigma_min[:B], cond)

    else:

        def one(x: torch.Tensor, cond: Condition) -> torch.Tensor:
            return net(x, sigma_max[: x.shape[0]], cond)

    def denoise() -> object:  # in the planner's worker chunks where it has several
        return planner.in_chunks(one, x, cond)

    def select() -> object:
        values = selection_values(m.critic, x, planner.pessimism).view(E, N)  # (E, N)
        best = values.argmax(dim=1)  # (E,)
        chosen = x.view(E, N, H, D)[torch.arange(E, device=device), best]  # (E, H, D)
        return m.inverse_dynamics(chosen[:, 0], chosen[:, 1])

    denoiser_ms = 1000 * median(_time(denoise, device, warmup, repeats))
    select_ms = 1000 * median(_time(select, device, warmup, repeats))
    return {
        "sampler": planner.sampler,
        "envs": E,
        "candidates": N,
        "batch": E * N,
        "repeats": repeats,
        "denoiser_ms": denoiser_ms,
        "critic_invdyn_ms": select_ms,
        "c": select_ms / denoiser_ms,
    }
