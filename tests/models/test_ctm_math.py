"""CTM student math: G(x, t, t) = x, inpainting, gradients of the CTM loss, the EMA direction."""

import copy
import math

import pytest
import torch

from ctp.conditioning import Condition
from ctp.consistency.loss import CTMConfig, CTMLoss, DSMLoss, sample_ctm_times
from ctp.consistency.precond import CTMPrecond
from ctp.consistency.sampler import ctm_sample, ctm_times
from ctp.diffusion.precond import EDMConfig, EDMPrecond
from ctp.nets.transformer import PlanTransformer, TransformerConfig
from ctp.training.ema import ema_update, frozen_copy

H, D = 6, 3
SMALL = TransformerConfig(d_model=16, heads=2, depth=1)


def make_models(seed=0):
    torch.manual_seed(seed)
    edm = EDMConfig()
    teacher = EDMPrecond(PlanTransformer(D, H, SMALL, s_embedding=False), edm)
    with torch.no_grad():
        teacher.net.output.weight.normal_(0, 0.1)
    student = CTMPrecond.from_teacher(teacher, PlanTransformer(D, H, SMALL, s_embedding=True))
    with torch.no_grad():
        student.net.s_embed.mlp[2].weight.normal_(0, 0.1)
    return teacher, student


def test_G_is_identity_when_s_equals_t():
    _, student = make_models()
    x = torch.randn(5, H, D)
    t = torch.tensor([0.01, 0.5, 3.0, 20.0, 80.0])
    assert torch.equal(student(x, t, t), x)


def test_student_starts_as_teacher_denoiser():
    teacher, _ = make_models()
    student = CTMPrecond.from_teacher(teacher, PlanTransformer(D, H, SMALL, s_embedding=True))
    x = torch.randn(4, H, D) * 3
    t = torch.full((4,), 3.0)
    s = torch.full((4,), 0.5)
    torch.testing.assert_close(student.g(x, t, s), teacher(x, t))


def test_student_output_keeps_the_conditioning_state():
    _, student = make_models()
    first = torch.randn(4, D)
    cond = Condition(first)
    out = student(torch.randn(4, H, D) * 80, torch.full((4,), 80.0), torch.full((4,), 0.002), cond)
    assert torch.equal(out[:, 0], first)
    times = ctm_times(2, "karras", sigma_min=0.002, sigma_max=80.0, rho=7.0)
    plans = ctm_sample(student, torch.randn(4, H, D) * 80, times, cond, clip=True)
    assert torch.equal(plans[:, 0], first)


def test_ctm_loss_gradient_reaches_student_only():
    teacher, student = make_models()
    teacher.requires_grad_(False)
    target = frozen_copy(student)
    cfg = CTMConfig(num_bins=10, max_heun_steps=4)
    loss_fn = CTMLoss(cfg, EDMConfig())
    x0 = torch.randn(8, H, D) * 0.5
    loss, _ = loss_fn(student, target, teacher, x0, Condition(x0[:, 0]))
    loss.mean().backward()
    grads = [p.grad for p in student.parameters() if p.grad is not None]
    assert grads and sum(float(g.abs().sum()) for g in grads) > 0
    assert all(p.grad is None for p in teacher.parameters())
    assert all(p.grad is None for p in target.parameters())


def test_dsm_loss_trains_g_at_s_equals_t():
    _, student = make_models()
    loss = DSMLoss(CTMConfig(), EDMConfig())(student, torch.randn(8, H, D), None).mean()
    loss.backward()
    assert student.net.output.weight.grad.abs().sum() > 0


def test_ctm_times_are_ordered_on_the_grid():
    cfg = CTMConfig(num_bins=12, max_heun_steps=5)
    gen = torch.Generator().manual_seed(0)
    for _ in range(50):
        times = sample_ctm_times(64, cfg, gen, "cpu")
        assert 1 <= times.k <= 5
        assert bool((times.u == times.t + times.k).all())
        assert bool((times.s >= times.u).all()) and bool((times.s <= 11).all())
        assert bool((times.t >= 0).all())


def test_ema_moves_target_toward_online_by_one_minus_mu():
    online = torch.nn.Linear(3, 2)
    target = copy.deepcopy(online)
    with torch.no_grad():
        for p in target.parameters():
            p.zero_()
        for p in online.parameters():
            p.fill_(1.0)
    ema_update(target, online, mu=0.9)
    for p in target.parameters():
        torch.testing.assert_close(p, torch.full_like(p, 0.1))


def test_ema_ramp_up_follows_edm_and_reaches_mu():
    from ctp.training.ema import ema_decay

    mu = 0.999
    halflife = math.log(0.5) / math.log(mu)
    # Early on the half-life is 5 % of the steps so far: 0.5 ** (1 / (0.05 * 100)) at step 99.
    assert ema_decay(99, mu, 0.05) == pytest.approx(0.5 ** (1 / 5.0))
    assert ema_decay(99, mu, 0.05) < mu
    late = int(halflife / 0.05) + 10
    assert ema_decay(late, mu, 0.05) == pytest.approx(mu)
    assert ema_decay(5, mu, 0.0) == mu
