"""The planner's switches (amp, compile, CUDA graphs) on the CPU: the same outputs as the plain path,
or near them (bf16).

torch.compile runs with the "aot_eager" backend here: it traces the denoiser (and, for training,
the backward) like inductor does, without inductor's C++ build, which takes half a minute on CPU.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import threading

import numpy as np
import pytest
import torch

from ctp.conditioning import Condition
from ctp.config import preset
from ctp.errors import CTPError
from ctp.models import (
    RunModels,
)
from ctp.planning.planner import Planner
from ctp.training.batches import Batch
from ctp.training.stages import StudentStage, TeacherStage
from helpers import tiny_models

OBS = np.array([[1.0, 1.0, 0.0, 0.0], [3.0, 1.0, 0.1, -0.1], [3.0, 3.0, 0.0, 0.0]], np.float32)
GOALS = np.array([[1.0, 1.0, 0.0, 0.0]] * 3, np.float32)


@pytest.fixture
def eager_compile(monkeypatch):
    real = torch.compile
    monkeypatch.setattr(torch, "compile", functools.partial(real, backend="aot_eager"))
    yield
    torch._dynamo.reset()


@pytest.fixture(scope="module")
def models() -> RunModels:
    """Tiny maze2d models with every weight random (the zero-initialised output layers too)."""
    return tiny_models(random_weights=True)


def _decisions(planner: Planner, goals: bool = False) -> list:
    """Two decisions of 3 environments, then one of 2 (a new shape)."""
    g = GOALS if goals else None
    out = [planner.plan(OBS, g), planner.plan(OBS, g), planner.plan(OBS[:2], None)]
    return [(r.candidates, r.values, r.best, r.plans, r.actions) for r in out]


def _assert_same(a: list, b: list, atol: float = 0.0) -> None:
    for ra, rb in zip(a, b, strict=True):
        for x, y in zip(ra, rb, strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=atol, rtol=0)


@pytest.mark.parametrize("sampler", ["ctm", "diffusion"])
def test_cpu_plans_in_fp32_unless_asked_and_cuda_graphs_change_nothing(models, sampler):
    plain = _decisions(Planner(models, sampler=sampler, steps=2, seed=5, amp=False))
    default = Planner(models, sampler=sampler, steps=2, seed=5, cuda_graphs=True)
    assert not default.amp and not default.cuda_graphs  # bf16 by default and graphs: CUDA only
    _assert_same(plain, _decisions(default))
    candidates = plain[0][0]
    assert candidates.shape == (3, 4, 8, 4) and candidates.std() > 0.05


@pytest.mark.parametrize("sampler", ["ctm", "diffusion"])
def test_bf16_on_cpu_when_asked_stays_near_fp32(models, sampler):
    plain = _decisions(Planner(models, sampler=sampler, steps=2, seed=5, amp=False))
    bf16 = Planner(models, sampler=sampler, steps=2, seed=5, amp=True)
    assert bf16.amp
    low = _decisions(bf16)
    for (c32, v32, _, _, a32), (c16, v16, _, _, a16) in zip(plain, low, strict=True):
        assert c16.dtype == torch.float32 and v16.dtype == torch.float32  # returned in fp32
        # bf16 keeps 8 bits of mantissa: about 0.4 % of each value, compounded over the layers
        torch.testing.assert_close(c16, c32, atol=0.05, rtol=0.05)
        assert not torch.equal(c16, c32)  # it did run in bf16
        torch.testing.assert_close(v16, v32, atol=0.05, rtol=0.05)
        np.testing.assert_allclose(a16, a32, atol=0.1)


@pytest.mark.parametrize("sampler", ["ctm", "diffusion"])
def test_compiled_denoiser_plans_the_same(models, sampler, eager_compile):
    plain = _decisions(Planner(models, sampler=sampler, steps=2, seed=5), goals=True)
    compiled = Planner(models, sampler=sampler, steps=2, seed=5, compile=True)
    assert compiled._denoiser is not (models.student if sampler == "ctm" else models.teacher)
    _assert_same(plain, _decisions(compiled, goals=True), atol=1e-5)


class _Sampler:
    def __init__(self, horizon: int):
        self.horizon, self.rng = horizon, np.random.default_rng(0)

    def sample(self, n: int) -> Batch:
        states = torch.from_numpy(self.rng.uniform(-1, 1, (n, self.horizon, 4))).float()
        return Batch(states, torch.zeros(n, 2), states[:, 1], torch.zeros(n))


def test_compiled_training_steps_match_eager(eager_compile):
    cfg = preset("tiny", "maze2d-umaze-v1")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, device="cpu"))
    compiled_cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, compile=True))
    cpu, H = torch.device("cpu"), cfg.data.horizon

    def run(c) -> list[torch.Tensor]:
        torch.manual_seed(0)
        teacher = TeacherStage(c, _Sampler(H), cpu, 4)
        for step in range(2):
            teacher.step(step)
        student = StudentStage(c, _Sampler(H), cpu, 4, copy.deepcopy(teacher.ema))
        for step in range(6):  # GAN phase with adaptive weights from step 4
            student.step(step)
        return [p.detach().clone() for s in (teacher, student) for p in s.model.parameters()]

    torch.manual_seed(0)
    assert hasattr(TeacherStage(compiled_cfg, None, cpu, 4).train_model, "_orig_mod")
    for a, b in zip(run(cfg), run(compiled_cfg), strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("sampler", ["ctm", "diffusion"])
@pytest.mark.parametrize("workers", [2, 5])
def test_candidates_in_worker_chunks_plan_as_one_batch(models, sampler, workers):
    plain = _decisions(Planner(models, sampler=sampler, steps=2, seed=5), goals=True)
    split = Planner(models, sampler=sampler, steps=2, seed=5, workers=workers)
    # 3 x 4 = 12 rows: 2 chunks of 6, or 5 of 2 or 3 rows; only matrix blocking may differ
    # (raw states up to about 5: 1e-5 is a few float32 ulps)
    _assert_same(plain, _decisions(split, goals=True), atol=1e-5)


def test_worker_chunks_cover_the_rows_in_order_on_the_worker_threads(models):
    planner = Planner(models, workers=3)
    seen = []

    def fn(x, cond):
        seen.append((threading.get_ident(), x.shape[0], torch.is_inference_mode_enabled()))
        assert torch.equal(cond.first, x[:, 0])
        return x + 1

    x = torch.arange(10 * 2 * 4, dtype=torch.float32).view(10, 2, 4)  # (B, H, D)
    with torch.inference_mode():
        out = planner.in_chunks(fn, x, Condition(x[:, 0].clone()))
    assert torch.equal(out, x + 1)
    assert sorted(n for _, n, _ in seen) == [3, 3, 4]
    assert all(inference for _, _, inference in seen)
    assert threading.get_ident() not in {t for t, _, _ in seen}


def test_worker_chunks_keep_the_caller_s_bf16_autocast(models):
    plain = _decisions(Planner(models, sampler="ctm", steps=2, seed=5))
    bf16 = _decisions(Planner(models, sampler="ctm", steps=2, seed=5, amp=True))
    split = _decisions(Planner(models, sampler="ctm", steps=2, seed=5, amp=True, workers=2))
    for (c32, *_), (c16, *_), (cw, *_) in zip(plain, bf16, split, strict=True):
        assert not torch.equal(cw, c32)  # the workers ran in bf16 too
        torch.testing.assert_close(cw, c16, atol=1e-2, rtol=1e-2)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"workers": 0}, "workers must be at least 1, got 0"),
        ({"workers": 2, "compile": True}, "workers > 1 runs eager on the CPU only"),
    ],
)
def test_workers_refuse_what_they_cannot_run(models, kwargs, message):
    with pytest.raises(CTPError, match=message):
        Planner(models, **kwargs)


def test_planners_with_the_same_workers_share_one_pool(models):
    a, b, c = Planner(models, workers=2), Planner(models, workers=2), Planner(models, workers=3)
    assert a._pool is b._pool and a._pool is not c._pool
    assert Planner(models)._pool is None
