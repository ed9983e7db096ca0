"""GAM's action head in PyTorch (reference ``ActionHeadV2``, pool_mode "mean").

Per slot: mean of the valid views' action tokens -> ReLU(Linear(D, hidden)) -> (+ a
learned embedding per chunk step) -> residual blocks ``x + ReLU(Linear(LN(x)))`` -> LN
-> Linear(hidden, A) (or Linear(hidden, C A) without chunk embeddings).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelSpec


class ResBlock(nn.Module):
    def __init__(self, dim: int, eps: float):
        super().__init__()
        self.norm = nn.LayerNorm(dim, eps=eps)
        self.linear = nn.Linear(dim, dim)

    def forward(self, x):
        return x + F.relu(self.linear(self.norm(x)))


class ActionHead(nn.Module):
    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        h = spec.head_hidden
        if spec.head_chunk_embed:
            self.chunk_pos_embed = nn.Parameter(torch.zeros(spec.chunk, h))
        self.input_proj = nn.Linear(spec.backbone.width, h)
        self.blocks = nn.ModuleList(
            ResBlock(h, spec.head_norm_eps) for _ in range(spec.head_blocks)
        )
        self.norm_out = nn.LayerNorm(h, eps=spec.head_norm_eps)
        out = spec.action_dim if spec.head_chunk_embed else spec.action_dim * spec.chunk
        self.output = nn.Linear(h, out)

    def forward(self, tokens: torch.Tensor, view_valid: torch.Tensor) -> torch.Tensor:
        """tokens (B, S, V, D), view_valid (B, S, V) bool -> actions (B, S, C, A) float32."""
        w = view_valid.to(tokens.dtype)[..., None]
        pooled = (tokens * w).sum(dim=2) / w.sum(dim=2).clamp(min=1.0)
        x = F.relu(self.input_proj(pooled.to(self.input_proj.weight.dtype)))
        if self.spec.head_chunk_embed:
            x = x[:, :, None, :] + self.chunk_pos_embed
        for blk in self.blocks:
            x = blk(x)
        y = self.output(self.norm_out(x)).float()
        b, s = tokens.shape[:2]
        return y.reshape(b, s, self.spec.chunk, self.spec.action_dim)
