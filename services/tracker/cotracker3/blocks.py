"""Transformer blocks of CoTracker3's update transformer: multi-head attention with a fused key-value
projection, pre-norm self- and cross-attention blocks with a GELU(tanh) MLP."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Mlp(nn.Module):
    """Linear, GELU (exact or tanh-approximated), Linear."""

    def __init__(self, in_features: int, hidden_features: int, out_features: int | None = None, tanh: bool = False):
        super().__init__()
        self.fc1 = nn.Linear(in_features, hidden_features)
        self.act = nn.GELU(approximate="tanh" if tanh else "none")
        self.fc2 = nn.Linear(hidden_features, out_features or in_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Attention(nn.Module):
    """Multi-head attention, ``heads`` of ``head_dim``; keys and values from one projection (keys first),
    scores scaled by ``head_dim ** -0.5``, no mask."""

    def __init__(self, dim: int, context_dim: int | None = None, heads: int = 8, head_dim: int = 48) -> None:
        super().__init__()
        inner = heads * head_dim
        self.heads = heads
        self.scale = head_dim**-0.5
        self.to_q = nn.Linear(dim, inner)
        self.to_kv = nn.Linear(context_dim or dim, 2 * inner)
        self.to_out = nn.Linear(inner, dim)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """x: (M, L, dim) queries; context: (M, L2, context_dim) (default x). Returns (M, L, dim)."""
        M, L, _ = x.shape
        k, v = self.to_kv(x if context is None else context).chunk(2, dim=-1)
        q = self.to_q(x).view(M, L, self.heads, -1).transpose(1, 2)
        k = k.reshape(M, k.shape[1], self.heads, -1).transpose(1, 2)
        v = v.reshape(M, v.shape[1], self.heads, -1).transpose(1, 2)
        out = F.scaled_dot_product_attention(q, k, v, scale=self.scale)
        return self.to_out(out.transpose(1, 2).reshape(M, L, -1))


class AttnBlock(nn.Module):
    """Pre-norm self-attention block: ``x + attn(norm(x))`` then ``x + mlp(norm(x))``; norms without affine
    parameters, eps 1e-6."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(dim, heads=heads, head_dim=dim // heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), tanh=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class CrossAttnBlock(nn.Module):
    """Pre-norm cross-attention block: ``x`` attends to ``context``; the context's norm is affine (eps 1e-5),
    the others are not (eps 1e-6)."""

    def __init__(self, dim: int, context_dim: int, heads: int, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.norm_context = nn.LayerNorm(context_dim)
        self.cross_attn = Attention(dim, context_dim=context_dim, heads=heads, head_dim=dim // heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio), tanh=True)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        x = x + self.cross_attn(self.norm1(x), self.norm_context(context))
        return x + self.mlp(self.norm2(x))
