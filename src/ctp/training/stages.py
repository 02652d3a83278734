"""The four training stages. Each owns its networks, optimizers and EMA, and takes one step at a time.

A stage exposes `state_dict()`/`load_state_dict()` for resuming and `final_module()` for the
weights the planner uses.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn

from ctp.conditioning import Condition
from ctp.config import RunConfig
from ctp.consistency.loss import (
    CTMLoss,
    DSMLoss,
    adaptive_weight,
    discriminator_hinge_loss,
    generator_gan_loss,
)
from ctp.consistency.precond import CTMPrecond
from ctp.diffusion.loss import EDMLoss
from ctp.diffusion.precond import EDMPrecond
from ctp.models import build_critic, build_discriminator, build_inverse_dynamics, build_teacher
from ctp.planning.critic import critic_loss
from ctp.planning.inverse_dynamics import inverse_dynamics_loss
from ctp.training.batches import Batch, WindowSampler
from ctp.training.ema import ema_update, frozen_copy


def _condition(batch: Batch, cfg: RunConfig) -> Condition:
    last = batch.states[:, -1] if cfg.data.goal_inpainting else None
    return Condition(batch.states[:, 0], last)


class _Stage:
    """Shared bookkeeping: optimizer step with clipping, autocast, state dicts."""

    name = ""

    def __init__(self, cfg: RunConfig, sampler: WindowSampler, device: torch.device):
        self.cfg, self.sampler, self.device = cfg, sampler, device
        self.generator = torch.Generator().manual_seed(cfg.train.seed + 1)
        self.stage_cfg = getattr(cfg.train, self.name)
        self._modules: dict[str, nn.Module] = {}
        self._optimizers: dict[str, torch.optim.Optimizer] = {}

    def autocast(self):
        if self.device.type == "cuda" and self.cfg.train.amp:
            return torch.autocast("cuda", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _apply(self, loss: torch.Tensor, module: nn.Module, opt: torch.optim.Optimizer) -> float:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        clip = self.cfg.train.grad_clip
        norm = torch.nn.utils.clip_grad_norm_(
            module.parameters(), clip if clip > 0 else float("inf")
        )
        opt.step()
        return float(norm)

    def state_dict(self) -> dict:
        return {
            "modules": {k: m.state_dict() for k, m in self._modules.items()},
            "optimizers": {k: o.state_dict() for k, o in self._optimizers.items()},
            "generator": self.generator.get_state(),
            "data_rng": self.sampler.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        for k, m in self._modules.items():
            m.load_state_dict(state["modules"][k])
        for k, o in self._optimizers.items():
            o.load_state_dict(state["optimizers"][k])
        self.generator.set_state(state["generator"])
        self.sampler.rng.bit_generator.state = state["data_rng"]


class TeacherStage(_Stage):
    """EDM teacher D_phi (paper eq. for L(phi)) with an EMA copy for sampling."""

    name = "teacher"

    def __init__(self, cfg, sampler, device, obs_dim: int):
        super().__init__(cfg, sampler, device)
        self.model = build_teacher(cfg, obs_dim).to(device)
        self.ema = frozen_copy(self.model)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.stage_cfg.lr)
        self.loss = EDMLoss()
        self._modules = {"model": self.model, "ema": self.ema}
        self._optimizers = {"opt": self.opt}

    def step(self, step: int) -> dict[str, float]:
        batch = self.sampler.sample(self.stage_cfg.batch_size)
        with self.autocast():
            loss = self.loss(
                self.model, batch.states, _condition(batch, self.cfg), generator=self.generator
            )
            loss = loss.mean()
        norm = self._apply(loss, self.model, self.opt)
        ema_update(self.ema, self.model, self.cfg.train.teacher_ema)
        return {"loss": loss.item(), "grad_norm": norm}

    def final_module(self) -> nn.Module:
        return self.ema


class StudentStage(_Stage):
    """CTM student G_theta distilled from the EMA teacher: CTM + DSM, then + GAN (paper eq. for L)."""

    name = "student"

    def __init__(self, cfg, sampler, device, obs_dim: int, teacher: EDMPrecond):
        super().__init__(cfg, sampler, device)
        from ctp.models import build_student

        self.teacher = teacher.to(device).eval().requires_grad_(False)
        self.model: CTMPrecond = build_student(cfg, obs_dim, teacher).to(device)
        self.target = frozen_copy(self.model)
        self.disc = build_discriminator(cfg, obs_dim).to(device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.stage_cfg.lr)
        self.disc_opt = torch.optim.RAdam(
            self.disc.parameters(), lr=cfg.ctm.disc_lr, betas=(0.5, 0.9)
        )
        self.ctm_loss = CTMLoss(cfg.ctm, cfg.edm)
        self.dsm_loss = DSMLoss(cfg.ctm, cfg.edm)
        self._modules = {"model": self.model, "target": self.target, "disc": self.disc}
        self._optimizers = {"opt": self.opt, "disc_opt": self.disc_opt}

    def _gan_on(self, step: int) -> bool:
        c = self.cfg.ctm
        return c.gan_start_step >= 0 and step >= c.gan_start_step and c.lambda_gan > 0

    def step(self, step: int) -> dict[str, float]:
        c = self.cfg.ctm
        batch = self.sampler.sample(self.stage_cfg.batch_size)
        cond = _condition(batch, self.cfg)
        gan = self._gan_on(step)
        # After the warm phase, odd steps update the discriminator, even steps the generator.
        if gan and (step - c.gan_start_step) % 2 == 1:
            with torch.no_grad(), self.autocast():
                fake = self.ctm_loss.estimate(
                    self.model, self.target, batch.states, cond, generator=self.generator
                )
            with self.autocast():
                d_loss = discriminator_hinge_loss(self.disc(batch.states), self.disc(fake)).mean()
            self._apply(d_loss, self.disc, self.disc_opt)
            return {"disc_loss": d_loss.item()}

        with self.autocast():
            ctm, x_est = self.ctm_loss(
                self.model, self.target, self.teacher, batch.states, cond, generator=self.generator
            )
            l_ctm = ctm.mean()
            l_dsm = self.dsm_loss(self.model, batch.states, cond, generator=self.generator).mean()
            last = self.model.net.output.weight
            lam_dsm = c.lambda_dsm
            if c.adaptive_dsm:
                lam_dsm = lam_dsm * adaptive_weight(l_ctm, l_dsm, last, lo=0.0, hi=1e4)
            total = l_ctm + lam_dsm * l_dsm
            metrics = {"ctm_loss": l_ctm.item(), "dsm_loss": l_dsm.item()}
            if gan:
                self.disc.requires_grad_(False)
                l_gan = generator_gan_loss(self.disc(x_est)).mean()
                lam_gan = c.lambda_gan
                if c.adaptive_gan:
                    lam_gan = lam_gan * adaptive_weight(l_ctm, l_gan, last, lo=0.01, hi=10.0)
                total = total + lam_gan * l_gan
                metrics["gan_loss"] = l_gan.item()
        norm = self._apply(total, self.model, self.opt)
        self.disc.requires_grad_(True)
        ema_update(self.target, self.model, c.target_ema)
        metrics |= {"loss": total.item(), "grad_norm": norm}
        return metrics

    def final_module(self) -> nn.Module:
        return self.target


class InverseDynamicsStage(_Stage):
    """h_varphi(s_k, s_{k+M}) -> a_k by MSE (paper eq. for L(varphi))."""

    name = "inverse_dynamics"

    def __init__(self, cfg, sampler, device, obs_dim: int, act_dim: int):
        super().__init__(cfg, sampler, device)
        self.model = build_inverse_dynamics(cfg, obs_dim, act_dim).to(device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.stage_cfg.lr)
        self._modules = {"model": self.model}
        self._optimizers = {"opt": self.opt}

    def step(self, step: int) -> dict[str, float]:
        b = self.sampler.sample(self.stage_cfg.batch_size)
        with self.autocast():
            loss = inverse_dynamics_loss(
                self.model, b.states[:, 0], b.next_states, b.actions
            ).mean()
        norm = self._apply(loss, self.model, self.opt)
        return {"loss": loss.item(), "grad_norm": norm}

    def final_module(self) -> nn.Module:
        return self.model


class CriticStage(_Stage):
    """V_alpha(x_0) -> normalised R_k by MSE on dataset windows (paper eq. for L_critic)."""

    name = "critic"

    def __init__(self, cfg, sampler, device, obs_dim: int):
        super().__init__(cfg, sampler, device)
        self.model = build_critic(cfg, obs_dim).to(device)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.stage_cfg.lr)
        self._modules = {"model": self.model}
        self._optimizers = {"opt": self.opt}

    def step(self, step: int) -> dict[str, float]:
        b = self.sampler.sample(self.stage_cfg.batch_size)
        with self.autocast():
            loss = critic_loss(self.model, b.states, b.returns).mean()
        norm = self._apply(loss, self.model, self.opt)
        return {"loss": loss.item(), "grad_norm": norm}

    def final_module(self) -> nn.Module:
        return self.model
