"""A DiT-style Transformer over the H state tokens of a plan.

`PlanTransformer` maps (x, c_noise, c_noise_s, cond) -> F_x with x of shape (B, H, obs_dim). It
knows nothing about noise schedules: the wrappers in `ctp.diffusion` and `ctp.consistency` compute
the scalings and feed it c_in * x and c_noise. The optional second embedding (for the CTM target
time s) is added to the t-embedding, as in the CTM reference network. The conditioning state s_k
(data scale) is embedded too and added to the same modulation vector, so every token sees it at
every noise level (inpainting alone hides it at high noise: docs/choices.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ctp.nets.embeddings import FourierEmbedding


@dataclass(frozen=True)
class TransformerConfig:
    """Shape of the plan Transformer."""

    d_model: int = 256
    """Width of every token."""
    heads: int = 4
    """Attention heads."""
    depth: int = 2
    """Number of Transformer blocks (paper: 2; AntMaze medium 8, large 12)."""
    mlp_ratio: float = 4.0
    """Hidden width of each block's MLP relative to d_model."""

    def __post_init__(self) -> None:
        if self.d_model % self.heads != 0:
            raise ValueError(f"d_model={self.d_model} must be divisible by heads={self.heads}")
        if self.depth < 1:
            raise ValueError(f"depth={self.depth} must be at least 1")


class _Block(nn.Module):
    """Pre-norm attention + MLP, each modulated by the noise embedding (adaLN-Zero)."""

    def __init__(self, d_model: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(d_model, elementwise_affine=False)
        self.attn = nn.MultiheadAttention(d_model, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(d_model, elementwise_affine=False)
        hidden = int(d_model * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(d_model, hidden), nn.GELU(), nn.Linear(hidden, d_model))
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 6 * d_model))
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)

    def forward(self, h: Tensor, emb: Tensor) -> Tensor:
        # h: (B, H, d), emb: (B, d)
        shift1, scale1, gate1, shift2, scale2, gate2 = self.modulation(emb)[:, None].chunk(
            6, dim=-1
        )
        a = self.norm1(h) * (1 + scale1) + shift1
        h = h + gate1 * self.attn(a, a, a, need_weights=False)[0]
        m = self.norm2(h) * (1 + scale2) + shift2
        return h + gate2 * self.mlp(m)


class PlanTransformer(nn.Module):
    """F(x, c_noise[, c_noise_s]) for plans x of shape (B, H, obs_dim)."""

    def __init__(self, obs_dim: int, horizon: int, config: TransformerConfig, *, s_embedding: bool):
        super().__init__()
        d = config.d_model
        self.obs_dim, self.horizon = obs_dim, horizon
        self.input = nn.Linear(obs_dim, d)
        self.position = nn.Parameter(torch.randn(1, horizon, d) * 0.02)
        self.t_embed = FourierEmbedding(d)
        # The s-embedding starts at zero output, so a student copied from the teacher starts
        # exactly as the teacher's denoiser (see docs/choices.md).
        self.s_embed = FourierEmbedding(d) if s_embedding else None
        if self.s_embed is not None:
            nn.init.zeros_(self.s_embed.mlp[2].weight)
            nn.init.zeros_(self.s_embed.mlp[2].bias)
        self.cond_embed = nn.Sequential(nn.Linear(obs_dim, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(
            _Block(d, config.heads, config.mlp_ratio) for _ in range(config.depth)
        )
        self.final_norm = nn.LayerNorm(d, elementwise_affine=False)
        self.final_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.output = nn.Linear(d, obs_dim)
        nn.init.zeros_(self.final_modulation[1].weight)
        nn.init.zeros_(self.final_modulation[1].bias)
        nn.init.zeros_(self.output.weight)
        nn.init.zeros_(self.output.bias)

    def forward(
        self,
        x: Tensor,
        c_noise: Tensor,
        c_noise_s: Tensor | None = None,
        cond: Tensor | None = None,
    ) -> Tensor:
        """x (B, H, obs_dim), c_noise (B,), c_noise_s (B,) or None, cond (B, obs_dim) or None."""
        B, H, D = x.shape
        emb = self.t_embed(c_noise)  # (B, d)
        if self.s_embed is not None:
            if c_noise_s is None:
                raise ValueError("this network was built with an s-embedding: pass c_noise_s")
            emb = emb + self.s_embed(c_noise_s)
        if cond is not None:
            emb = emb + self.cond_embed(cond)
        h = self.input(x) + self.position[:, :H]  # (B, H, d)
        for block in self.blocks:
            h = block(h, emb)
        shift, scale = self.final_modulation(emb)[:, None].chunk(2, dim=-1)
        h = self.final_norm(h) * (1 + scale) + shift
        return self.output(h)  # (B, H, obs_dim)
