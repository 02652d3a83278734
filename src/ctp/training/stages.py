"""The four training stages. Each owns its networks, optimizers and EMA, and takes one step at a time.

A stage exposes `state_dict()`/`load_state_dict()` for resuming and `final_module()` for the
weights the planner uses. Under torchrun every rank builds the same stage: the trained modules
are wrapped in DistributedDataParallel (`train_*` attributes; the plain `model` stays the one
that is saved, EMA-averaged and clipped), each rank draws `batch_size / K` windows and its own
noise, and EMA copies follow the synchronised weights (docs/scale-out.md).
"""

from __future__ import annotations

import contextlib

import torch
from torch import Tensor, nn

from ctp import distributed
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
from ctp.errors import CTPError
from ctp.models import build_critic, build_discriminator, build_inverse_dynamics, build_teacher
from ctp.planning.critic import critic_loss
from ctp.planning.inverse_dynamics import inverse_dynamics_loss
from ctp.training.batches import Batch, WindowSampler
from ctp.training.ema import ema_decay, ema_update, frozen_copy

RANK_SEED_STRIDE = 1_000_003
"""Rank r's noise generator is seeded with seed + 1 + r * RANK_SEED_STRIDE (rank 0: seed + 1)."""


def _condition(batch: Batch, cfg: RunConfig) -> Condition:
    last = batch.states[:, -1] if cfg.data.goal_inpainting else None
    return Condition(batch.states[:, 0], last)


def synced_adaptive_weight(
    main: Tensor, other: Tensor, last_layer: Tensor, *, lo: float, hi: float
) -> Tensor:
    """`adaptive_weight` of the global batch: last-layer gradients averaged over ranks first.

    Each rank's losses are means over its B / K windows, so the mean of the K per-rank gradients
    is the gradient of the global-batch mean, and ||grad main|| / (||grad other|| + 1e-4) is what
    one process with the whole batch computes. Every rank gets the same weight. The gradients
    come from torch.autograd.grad on the plain module's parameter: that runs no gradient
    accumulator, so DDP's reducer hooks do not fire and the later backward is unaffected.
    """
    reduce = distributed.all_reduce_mean if distributed.world_size() > 1 else None
    return adaptive_weight(main, other, last_layer, lo=lo, hi=hi, reduce=reduce)


class _Stage:
    """Shared bookkeeping: optimizer step with clipping, autocast, state dicts."""

    name = ""

    def __init__(self, cfg: RunConfig, sampler: WindowSampler, device: torch.device):
        self.cfg, self.sampler, self.device = cfg, sampler, device
        self.rank = distributed.rank()
        self.generator = torch.Generator().manual_seed(
            cfg.train.seed_of(self.name) + 1 + RANK_SEED_STRIDE * self.rank
        )
        self.stage_cfg = getattr(cfg.train, self.name)
        self.batch_size = distributed.per_rank_batch(
            self.stage_cfg.batch_size, f"train.{self.name}.batch_size"
        )
        self._modules: dict[str, nn.Module] = {}
        self._optimizers: dict[str, torch.optim.Optimizer] = {}

    def _trainable(self, module: nn.Module, *, backbone: bool = False) -> nn.Module:
        """`module` as the step calls it: DDP-wrapped across ranks; compiled too when it is a
        backbone and `cfg.train.compile` is set. Parameters are shared with `module`."""
        wrapped = distributed.data_parallel(module)
        if backbone and self.cfg.train.compile:
            wrapped = torch.compile(wrapped)
        return wrapped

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
        """Modules and optimizers (identical on every rank) and `rank_rngs`, one entry per rank
        with its noise generator and data RNG state (a collective: every rank must call it)."""
        rng = {
            "generator": self.generator.get_state(),
            "data": self.sampler.rng.bit_generator.state,
        }
        return {
            "modules": {k: m.state_dict() for k, m in self._modules.items()},
            "optimizers": {k: o.state_dict() for k, o in self._optimizers.items()},
            "rank_rngs": distributed.gather_objects(rng),
        }

    def load_state_dict(self, state: dict) -> None:
        rngs = state.get("rank_rngs")
        if rngs is None:  # a checkpoint from before per-rank streams: one process
            rngs = [{"generator": state["generator"], "data": state["data_rng"]}]
        if len(rngs) != distributed.world_size():
            raise CTPError(
                f"state/{self.name}.pt was written by {len(rngs)} training process(es), not "
                f"{distributed.world_size()}: resume with torchrun --nproc_per_node={len(rngs)}"
            )
        for k, m in self._modules.items():
            m.load_state_dict(state["modules"][k])
        for k, o in self._optimizers.items():
            o.load_state_dict(state["optimizers"][k])
        self.generator.set_state(rngs[self.rank]["generator"])
        self.sampler.rng.bit_generator.state = rngs[self.rank]["data"]


class TeacherStage(_Stage):
    """EDM teacher D_phi (paper eq. for L(phi)) with an EMA copy for sampling."""

    name = "teacher"

    def __init__(self, cfg, sampler, device, obs_dim: int):
        super().__init__(cfg, sampler, device)
        self.model = build_teacher(cfg, obs_dim).to(device)
        self.ema = frozen_copy(self.model)
        self.train_model = self._trainable(self.model, backbone=True)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.stage_cfg.lr)
        self.loss = EDMLoss()
        self._modules = {"model": self.model, "ema": self.ema}
        self._optimizers = {"opt": self.opt}

    def step(self, step: int) -> dict[str, float]:
        batch = self.sampler.sample(self.batch_size)
        with self.autocast():
            loss = self.loss(
                self.train_model,
                batch.states,
                _condition(batch, self.cfg),
                generator=self.generator,
            )
            loss = loss.mean()
        norm = self._apply(loss, self.model, self.opt)
        tc = self.cfg.train
        ema_update(self.ema, self.model, ema_decay(step, tc.teacher_ema, tc.ema_rampup))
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
        self.train_model = self._trainable(self.model, backbone=True)
        self.train_disc = self._trainable(self.disc)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.stage_cfg.lr)
        self.disc_opt = torch.optim.RAdam(
            self.disc.parameters(), lr=cfg.ctm.disc_lr, betas=(0.5, 0.9)
        )
        self.ctm_loss = CTMLoss(cfg.ctm, cfg.edm)
        self.dsm_loss = DSMLoss(cfg.ctm, cfg.edm)
        self.ema = frozen_copy(self.model)
        self._modules = {
            "model": self.model,
            "target": self.target,
            "ema": self.ema,
            "disc": self.disc,
        }
        self._optimizers = {"opt": self.opt, "disc_opt": self.disc_opt}

    def _keep_graph(self):
        """A compiled forward must keep its saved tensors for the adaptive weights' repeated
        torch.autograd.grad(retain_graph=True); AOTAutograd's donated buffers would free them."""
        if self.cfg.train.compile:
            from torch._functorch import config

            return config.patch(donated_buffer=False)
        return contextlib.nullcontext()

    def _gan_on(self, step: int) -> bool:
        c = self.cfg.ctm
        return c.gan_start_step >= 0 and step >= c.gan_start_step and c.lambda_gan > 0

    def step(self, step: int) -> dict[str, float]:
        c = self.cfg.ctm
        batch = self.sampler.sample(self.batch_size)
        cond = _condition(batch, self.cfg)
        gan = self._gan_on(step)
        # After the warm phase, odd steps update the discriminator, even steps the generator.
        # The branch depends on the step alone, so every rank takes the same one.
        if gan and (step - c.gan_start_step) % 2 == 1:
            with torch.no_grad(), self.autocast():
                fake = self.ctm_loss.estimate(
                    self.model, self.target, batch.states, cond, generator=self.generator
                )
            with self.autocast():
                d_real, d_fake = self.train_disc(batch.states), self.train_disc(fake)
                d_loss = discriminator_hinge_loss(d_real, d_fake).mean()
            self._apply(d_loss, self.disc, self.disc_opt)
            return {"disc_loss": d_loss.item()}

        with self.autocast(), self._keep_graph():
            ctm, x_est = self.ctm_loss(
                self.train_model,
                self.target,
                self.teacher,
                batch.states,
                cond,
                generator=self.generator,
            )
            l_ctm = ctm.mean()
            l_dsm = self.dsm_loss(
                self.train_model, batch.states, cond, generator=self.generator
            ).mean()
            last = self.model.net.output.weight
            lam_dsm = c.lambda_dsm
            if c.adaptive_dsm:
                lam_dsm = lam_dsm * synced_adaptive_weight(l_ctm, l_dsm, last, lo=0.0, hi=1e4)
            total = l_ctm + lam_dsm * l_dsm
            metrics = {"ctm_loss": l_ctm.item(), "dsm_loss": l_dsm.item()}
            if gan:
                # The plain discriminator: it gets no gradient here, so DDP must not expect one.
                self.disc.requires_grad_(False)
                l_gan = generator_gan_loss(self.disc(x_est)).mean()
                lam_gan = c.lambda_gan
                if c.adaptive_gan:
                    lam_gan = lam_gan * synced_adaptive_weight(l_ctm, l_gan, last, lo=0.01, hi=10.0)
                total = total + lam_gan * l_gan
                metrics["gan_loss"] = l_gan.item()
        norm = self._apply(total, self.model, self.opt)
        self.disc.requires_grad_(True)
        # Identical on every rank: the same target and the same synchronised online weights.
        ema_update(self.target, self.model, c.target_ema)
        tc = self.cfg.train
        ema_update(self.ema, self.model, ema_decay(step, tc.student_ema, tc.ema_rampup))
        metrics |= {"loss": total.item(), "grad_norm": norm}
        return metrics

    def final_module(self) -> nn.Module:
        return self.ema


class InverseDynamicsStage(_Stage):
    """h_varphi(s_k, s_{k+M}) -> a_k by MSE (paper eq. for L(varphi))."""

    name = "inverse_dynamics"

    def __init__(self, cfg, sampler, device, obs_dim: int, act_dim: int):
        super().__init__(cfg, sampler, device)
        self.model = build_inverse_dynamics(cfg, obs_dim, act_dim).to(device)
        self.train_model = self._trainable(self.model)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.stage_cfg.lr)
        self._modules = {"model": self.model}
        self._optimizers = {"opt": self.opt}

    def step(self, step: int) -> dict[str, float]:
        b = self.sampler.sample(self.batch_size)
        with self.autocast():
            loss = inverse_dynamics_loss(
                self.train_model,
                b.states[:, 0],
                b.next_states,
                b.actions,
                noise=self.cfg.train.inverse_dynamics_noise,
                generator=self.generator,
            ).mean()
        norm = self._apply(loss, self.model, self.opt)
        return {"loss": loss.item(), "grad_norm": norm}

    def final_module(self) -> nn.Module:
        return self.model


class CriticStage(_Stage):
    """V_alpha(x_0) -> normalised R_k on dataset windows: the paper's MSE (L_critic), or an
    expectile loss with tau = `train.critic_expectile`."""

    name = "critic"

    def __init__(self, cfg, sampler, device, obs_dim: int):
        super().__init__(cfg, sampler, device)
        self.model = build_critic(cfg, obs_dim).to(device)
        self.train_model = self._trainable(self.model)
        self.expectile = cfg.train.critic_expectile
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.stage_cfg.lr)
        self._modules = {"model": self.model}
        self._optimizers = {"opt": self.opt}

    def step(self, step: int) -> dict[str, float]:
        b = self.sampler.sample(self.batch_size)
        with self.autocast():
            loss = critic_loss(self.train_model, b.states, b.returns, self.expectile).mean()
        norm = self._apply(loss, self.model, self.opt)
        return {"loss": loss.item(), "grad_norm": norm}

    def final_module(self) -> nn.Module:
        return self.model
