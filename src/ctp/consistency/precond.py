"""CTM parameterisation (paper eq. for G_theta; Kim et al. 2023).

g_theta(x_t, t, s) = c_skip(t) x_t + c_out(t) F_theta(c_in(t) x_t, c_noise(t), c_noise(s))
G_theta(x_t, t, s) = (s / t) x_t + (1 - s / t) g_theta(x_t, t, s)

g_theta shares the teacher's EDM scalings of t; s enters only through the backbone's second
embedding. G(x, t, t) = x exactly, and with s = t the "denoised" output is g_theta.
"""

from __future__ import annotations

import copy

from torch import Tensor, nn

from ctp.conditioning import Condition, inpaint, network_input
from ctp.diffusion.precond import EDMConfig, EDMPrecond, edm_c_noise, edm_scalings
from ctp.nets.transformer import PlanTransformer


class CTMPrecond(nn.Module):
    """G_theta(x_t, t, s) around a backbone with an s-embedding, first state inpainted."""

    def __init__(self, net: PlanTransformer, cfg: EDMConfig):
        super().__init__()
        if net.s_embed is None:
            raise ValueError("a CTM student needs a backbone built with s_embedding=True")
        self.net, self.cfg = net, cfg

    @classmethod
    def from_teacher(cls, teacher: EDMPrecond, net: PlanTransformer) -> CTMPrecond:
        """A student whose backbone `net` copies every teacher weight; only the s-embedding is new."""
        missing, unexpected = net.load_state_dict(teacher.net.state_dict(), strict=False)
        if unexpected or any(not k.startswith("s_embed.") for k in missing):
            raise ValueError(f"teacher and student backbones differ: {missing=} {unexpected=}")
        return cls(net, copy.deepcopy(teacher.cfg))

    def g(self, x: Tensor, t: Tensor, s: Tensor, cond: Condition | None = None) -> Tensor:
        """g_theta(x_t, t, s): x (B, H, D), t and s (B,) -> (B, H, D)."""
        return inpaint(self._g(inpaint(x, cond), t, s, cond), cond)

    def _g(self, x: Tensor, t: Tensor, s: Tensor, cond: Condition | None) -> Tensor:
        """g_theta of an x whose known states are already written in; the output's known
        states are left as the network gives them (callers write them in)."""
        c_skip, c_out, c_in, c_noise = edm_scalings(t, self.cfg)
        c_noise_s = edm_c_noise(s)
        first = None if cond is None else cond.first
        F_x = self.net(network_input(x, c_in[:, None, None], cond), c_noise, c_noise_s, first)
        return c_skip[:, None, None] * x + c_out[:, None, None] * F_x

    def forward(self, x: Tensor, t: Tensor, s: Tensor, cond: Condition | None = None) -> Tensor:
        """G_theta(x_t, t, s): the jump from time t to time s <= t, (B, H, D)."""
        x = inpaint(x, cond)
        ratio = (s / t)[:, None, None]
        # g's known states need no writing in: G's are written in below
        G_x = ratio * x + (1 - ratio) * self._g(x, t, s, cond)
        return inpaint(G_x, cond)
