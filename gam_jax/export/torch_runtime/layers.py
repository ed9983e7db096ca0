"""Layers shared by the runtime's DA3, predictor and action head.

Numerics follow gam_jax: attention logits and softmax in float32, a query with no
visible key returns zeros (not a uniform average), RMS-norm statistics in float32.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Multi-head scaled dot-product attention.

    Args:
      q: (B, Tq, heads, hd); k, v: (B, Tk, heads, hd).
      mask: optional bool broadcastable to (B, heads, Tq, Tk); True = attend.

    Returns:
      (B, Tq, heads, hd) in the dtype of q.
    """
    qt, kt, vt = (x.transpose(1, 2) for x in (q, k, v))
    dtype = q.dtype
    if dtype != torch.float32:  # logits and softmax in float32, as gam_jax
        qt, kt, vt = qt.float(), kt.float(), vt.float()
    out = F.scaled_dot_product_attention(qt, kt, vt, attn_mask=mask)
    if mask is not None:
        # Rows without any visible key are NaN in SDPA; gam_jax gives zeros there.
        seen = mask.any(dim=-1, keepdim=True)
        out = torch.where(seen, out, torch.zeros((), dtype=out.dtype, device=out.device))
    return out.transpose(1, 2).to(dtype)


class RMSNorm(nn.Module):
    """``x / rms(x) * weight``, statistics in float32 (parameter ``weight``)."""

    def __init__(self, dim: int, eps: float):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x32 = x.float()
        y = x32 * torch.rsqrt(x32.pow(2).mean(-1, keepdim=True) + self.eps)
        return (y * self.weight.float()).to(x.dtype)


class LayerScale(nn.Module):
    """Per-channel residual gate ``gamma * x`` (parameter ``gamma``)."""

    def __init__(self, dim: int):
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma.to(x.dtype)


def rotate_half(x: torch.Tensor) -> torch.Tensor:
    half = x.shape[-1] // 2
    return torch.cat([-x[..., half:], x[..., :half]], dim=-1)
