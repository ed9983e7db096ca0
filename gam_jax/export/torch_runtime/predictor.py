"""GAM's causal future predictor in PyTorch, with the language prefix and a KV cache.

Sequence: ``[language (prefix mode) | step 0 | step 1 | ...]``, each step block
``[view 0 tokens (cls, patches) .. view V-1 tokens | proprio | prev-action]``. A token at
step s attends to the language (step -1) and every valid token of steps <= s; language
attends to language only. Blocks: RMS-norm -> bias-free self-attention (per-head RMS-norm
on q and k, then 4-D axial RoPE over (t, v, y, x)) -> LayerScale -> [cross-attention to
the language in ``cross_attn`` mode] -> RMS-norm -> SwiGLU -> LayerScale; invalid tokens
are zeroed after every block.

Parameter names are the reference ``GAMFuturePredictor``'s (``blocks.0.attn.qkv_proj``,
``future_visual_proj``, ...), so the state dict is the reference layout too.

Shapes: B batch, S steps, V views, N = 1 + P tokens per view, D backbone width, W width,
L language tokens, E language width, Tstep = V N + 2.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelSpec, PredictorSpec
from .layers import LayerScale, RMSNorm, attention

TYPE_CLS, TYPE_REGISTER, TYPE_PATCH, TYPE_PROPRIO, TYPE_ACTION = range(5)


# ----------------------------------------------------------------------------- 4-D RoPE
def split_dims(head_dim: int) -> tuple[int, int, int, int]:
    """Rotary dims per position column (t, v, y, x): (2, 6, 28, 28) for head_dim 64.

    The t column gets the first (smallest) group, as the reference applies it.
    """
    first = max(2, head_dim // 24)
    second = max(4, head_dim // 12)
    first += first % 2
    second += second % 2
    dim_y = (head_dim - first - second) // 2
    dim_y -= dim_y % 2
    dim_x = head_dim - first - second - dim_y
    if min(first, second, dim_y, dim_x) <= 0 or dim_x % 2:
        raise ValueError(f"head_dim {head_dim} is too small for the 4-D RoPE split")
    return first, second, dim_y, dim_x


def rope_tables(spec: PredictorSpec, positions: torch.Tensor):
    """positions int (..., T, 4) -> cos, sin (..., T, hd/2) float32."""
    freqs, axes = [], []
    for i, (dim, mult) in enumerate(zip(split_dims(spec.head_dim), spec.rope_mults, strict=True)):
        exps = np.arange(0, dim, 2, dtype=np.float32) / np.float32(dim)
        freqs.append((1.0 / (np.float32(spec.rope_theta * mult) ** exps)).astype(np.float32))
        axes.append(np.full(dim // 2, i))
    dev = positions.device
    freq = torch.from_numpy(np.concatenate(freqs)).to(dev)
    axis = torch.from_numpy(np.concatenate(axes)).to(dev)
    angles = positions.float().index_select(-1, axis) * freq
    return angles.cos(), angles.sin()


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """x (B, T, heads, hd), tables (T, hd/2) or (B, T, hd/2)."""
    if cos.dim() == 2:
        cos, sin = cos[None], sin[None]
    cos, sin = cos[:, :, None, :], sin[:, :, None, :]
    x32 = x.float()
    x1, x2 = x32.chunk(2, dim=-1)
    return torch.cat([x1 * cos - x2 * sin, x2 * cos + x1 * sin], dim=-1).to(x.dtype)


def step_positions(views: int, grid: int, step: int) -> torch.Tensor:
    """(Tstep, 4) positions of one step block: cls (t, v, 0, 0), patch (t, v, y, x),
    proprio (t, V, 0, 0), prev-action (t, V + 1, 0, 0)."""
    ys, xs = np.meshgrid(np.arange(grid), np.arange(grid), indexing="ij")
    rows = []
    for v in range(views):
        rows.append(np.array([[v, 0, 0]]))
        rows.append(np.stack([np.full(grid * grid, v), ys.ravel(), xs.ravel()], axis=1))
    rows.append(np.array([[views, 0, 0], [views + 1, 0, 0]]))
    vyx = np.concatenate(rows).astype(np.int64)
    t = np.full((vyx.shape[0], 1), step, np.int64)
    return torch.from_numpy(np.concatenate([t, vyx], axis=1))


def language_positions(length: int, views: int) -> torch.Tensor:
    """(L, 4): language token i at (-1, V + 2, i, 0)."""
    i = np.arange(length)
    return torch.from_numpy(
        np.stack([np.full_like(i, -1), np.full_like(i, views + 2), i, np.zeros_like(i)], 1)
    )


# ------------------------------------------------------------------------------ blocks
class KV(NamedTuple):
    """Keys/values of earlier tokens: per block (B, T, heads, hd); steps (T,); valid (B, T)."""

    k: list
    v: list
    steps: torch.Tensor
    valid: torch.Tensor


def concat_kv(parts) -> KV | None:
    parts = [p for p in parts if p is not None]
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    n = len(parts[0].k)
    return KV(
        k=[torch.cat([p.k[i] for p in parts], dim=1) for i in range(n)],
        v=[torch.cat([p.v[i] for p in parts], dim=1) for i in range(n)],
        steps=torch.cat([p.steps for p in parts]),
        valid=torch.cat([p.valid for p in parts], dim=1),
    )


class SelfAttention(nn.Module):
    def __init__(self, c: PredictorSpec):
        super().__init__()
        self.heads, self.head_dim = c.heads, c.head_dim
        self.qkv_proj = nn.Linear(c.width, 3 * c.width, bias=False)
        self.out_proj = nn.Linear(c.width, c.width, bias=False)
        self.q_norm = RMSNorm(c.head_dim, c.norm_eps)
        self.k_norm = RMSNorm(c.head_dim, c.norm_eps)

    def project(self, x, cos, sin):
        b, t, _ = x.shape
        q, k, v = self.qkv_proj(x).reshape(b, t, 3, self.heads, self.head_dim).unbind(2)
        return apply_rope(self.q_norm(q), cos, sin), apply_rope(self.k_norm(k), cos, sin), v


class CrossAttention(nn.Module):
    """Queries from the step tokens, keys/values from the language tokens (no RoPE)."""

    def __init__(self, c: PredictorSpec):
        super().__init__()
        self.heads, self.head_dim = c.heads, c.head_dim
        self.q_proj = nn.Linear(c.width, c.width, bias=False)
        self.kv_proj = nn.Linear(c.width, 2 * c.width, bias=False)
        self.out_proj = nn.Linear(c.width, c.width, bias=False)
        self.q_norm = RMSNorm(c.head_dim, c.norm_eps)
        self.k_norm = RMSNorm(c.head_dim, c.norm_eps)

    def context_kv(self, context):
        b, n, _ = context.shape
        k, v = self.kv_proj(context).reshape(b, n, 2, self.heads, self.head_dim).unbind(2)
        return self.k_norm(k), v

    def forward(self, x, k, v, keep):
        b, t, w = x.shape
        q = self.q_norm(self.q_proj(x).reshape(b, t, self.heads, self.head_dim))
        out = attention(q, k.to(q.dtype), v.to(q.dtype), keep[:, None, None, :])
        return self.out_proj(out.reshape(b, t, w))


class SwiGLU(nn.Module):
    def __init__(self, c: PredictorSpec):
        super().__init__()
        self.w_gate = nn.Linear(c.width, c.ffn_hidden, bias=False)
        self.w_up = nn.Linear(c.width, c.ffn_hidden, bias=False)
        self.w_down = nn.Linear(c.ffn_hidden, c.width, bias=False)

    def forward(self, x):
        return self.w_down(F.silu(self.w_gate(x)) * self.w_up(x))


class Block(nn.Module):
    """Names follow the reference: ``norm1 / attn / ls1 / norm2 / ffn / ls2`` in prefix
    mode, ``norm_self / self_attn / ls_self / norm_cross / cross_attn / ls_cross /
    norm_ffn / ffn / ls_ffn`` in cross_attn mode."""

    def __init__(self, c: PredictorSpec):
        super().__init__()
        self.cross = c.use_language and c.language_mode == "cross_attn"
        w, eps = c.width, c.norm_eps
        n = (
            ("norm_self", "self_attn", "ls_self", "norm_ffn", "ls_ffn")
            if self.cross
            else ("norm1", "attn", "ls1", "norm2", "ls2")
        )
        self._names = n
        self.add_module(n[0], RMSNorm(w, eps))
        self.add_module(n[1], SelfAttention(c))
        self.add_module(n[2], LayerScale(w))
        if self.cross:
            self.norm_cross = RMSNorm(w, eps)
            self.cross_attn = CrossAttention(c)
            self.ls_cross = LayerScale(w)
        self.add_module(n[3], RMSNorm(w, eps))
        self.ffn = SwiGLU(c)
        self.add_module(n[4], LayerScale(w))

    def project(self, x, cos, sin):
        m = self._modules
        return m[self._names[1]].project(m[self._names[0]](x), cos, sin)

    def finish(self, x, attn_out, cross=None):
        m = self._modules
        b, t = attn_out.shape[:2]
        x = x + m[self._names[2]](m[self._names[1]].out_proj(attn_out.reshape(b, t, -1)))
        if cross is not None:
            k, v, keep = cross
            x = x + self.ls_cross(self.cross_attn(self.norm_cross(x), k, v, keep))
        return x + m[self._names[4]](self.ffn(m[self._names[3]](x)))


class Language(NamedTuple):
    """Per-episode language state: prefix K/V, or per-block cross-attention (k, v, keep)."""

    prefix: KV | None
    cross: list | None


# --------------------------------------------------------------------------- predictor
class Predictor(nn.Module):
    """The reference ``GAMFuturePredictor`` layout; see the module docstring."""

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        c = spec.predictor
        self.c = c
        d, w = spec.backbone.width, c.width
        self.type_embed = nn.Parameter(torch.zeros(5, w))
        if c.use_language:
            self.lang_proj = nn.Linear(c.language_dim, w)
            self.lang_pos = nn.Parameter(torch.zeros(c.language_len, w))
            if c.language_mode == "prefix":
                self.lang_type_embed = nn.Parameter(torch.zeros(w))
        self.in_proj = nn.Module()
        self.in_proj.norm = nn.LayerNorm(d, eps=c.in_proj_eps)
        self.in_proj.mlp = nn.Sequential(nn.Linear(d, w), nn.GELU(), nn.Linear(w, w))
        self.proprio_token_proj = nn.Sequential(
            nn.Linear(spec.proprio_dim, w), nn.SiLU(), nn.Linear(w, w)
        )
        self.action_history_proj = nn.Sequential(
            nn.Linear(spec.chunk * spec.action_dim, w), nn.SiLU(), nn.Linear(w, w)
        )
        self.blocks = nn.ModuleList(Block(c) for _ in range(c.depth))
        self.out_visual_norm = RMSNorm(w, c.norm_eps)
        self.out_action_norm = RMSNorm(w, c.norm_eps)
        self.out_proprio_norm = RMSNorm(w, c.norm_eps)
        self.future_visual_proj = nn.Linear(w, d)
        self.action_proj = nn.Linear(w, d)
        self.future_proprio_proj = nn.Linear(w, spec.proprio_dim)

    def _rope(self, positions):
        return rope_tables(self.c, positions)

    def _run(self, x, cos, sin, steps, keep, prefix: KV | None, cross):
        """Every block on x (B, T, W) against [prefix K/V, own K/V]; returns y, K, V lists."""
        ks, vs = [], []
        for i, blk in enumerate(self.blocks):
            q, k, v = blk.project(x, cos, sin)
            ks.append(k)
            vs.append(v)
            if prefix is not None:
                k_all = torch.cat([prefix.k[i].to(k.dtype), k], dim=1)
                v_all = torch.cat([prefix.v[i].to(v.dtype), v], dim=1)
                kv_steps = torch.cat([prefix.steps, steps])
                kv_valid = torch.cat([prefix.valid, keep], dim=1)
            else:
                k_all, v_all, kv_steps, kv_valid = k, v, steps, keep
            mask = kv_valid[:, None, None, :] & (
                kv_steps[None, None, None, :] <= steps[None, None, :, None]
            )
            out = attention(q, k_all, v_all, mask)
            x = blk.finish(x, out, None if cross is None else cross[i])
            x = x * keep[..., None].to(x.dtype)
        return x, ks, vs

    def language_state(self, emb: torch.Tensor | None, mask: torch.Tensor | None) -> Language:
        """T5 states (B, L, E) and mask (B, L) bool -> the per-episode language state."""
        c = self.c
        if not c.use_language:
            return Language(prefix=None, cross=None)
        mask = mask.bool()
        x = self.lang_proj(emb.to(self.lang_proj.weight.dtype)) + self.lang_pos.to(emb.device)
        if c.language_mode == "prefix":
            x = (x + self.lang_type_embed) * mask[..., None].to(x.dtype)
            keep = mask if c.mask_language_padding else torch.ones_like(mask)
            steps = torch.full((c.language_len,), -1, dtype=torch.long, device=x.device)
            cos, sin = self._rope(language_positions(c.language_len, self.spec.views).to(x.device))
            _, ks, vs = self._run(x, cos, sin, steps, keep, None, None)
            return Language(prefix=KV(ks, vs, steps, keep), cross=None)
        keep = mask.clone()
        keep[:, 0] = mask[:, 0] | ~mask.any(dim=1)  # a row without tokens keeps its first
        cross = [(*blk.cross_attn.context_kv(x), keep) for blk in self.blocks]
        return Language(prefix=None, cross=cross)

    def embed_steps(self, tokens, proprio, prev_actions, step_valid, view_valid):
        """-> x (B, S Tstep, W), keep (B, S Tstep) bool; inputs as in :meth:`forward_steps`."""
        s_ = self.spec
        b, s, v, n, _ = tokens.shape
        dt = self.type_embed.dtype
        types = torch.full((n,), TYPE_PATCH, dtype=torch.long, device=tokens.device)
        types[0] = TYPE_CLS
        inp = self.in_proj.mlp(self.in_proj.norm(tokens.to(dt)))
        ctx = (inp + self.type_embed[types]) * view_valid[..., None, None].to(dt)
        ctx = ctx.reshape(b, s, v * n, -1)
        if not s_.proprio_input:  # GAMConfig.proprio_input / prev_action_input
            proprio = torch.zeros_like(proprio)
        if not s_.prev_action_input:
            prev_actions = torch.zeros_like(prev_actions)
        prop = self.proprio_token_proj(proprio.to(dt)) + self.type_embed[TYPE_PROPRIO]
        act = self.action_history_proj(prev_actions.reshape(b, s, -1).to(dt))
        act = act + self.type_embed[TYPE_ACTION]
        x = torch.cat([ctx, prop[:, :, None], act[:, :, None]], dim=2)
        x = x * step_valid[:, :, None, None].to(dt)
        ones = torch.ones(b, s, 2, dtype=torch.bool, device=tokens.device)
        keep = torch.cat([view_valid.repeat_interleave(n, dim=2), ones], dim=2)
        keep = keep & step_valid[:, :, None]
        return x.reshape(b, s * s_.tokens_per_step, -1), keep.reshape(b, -1)

    def heads(self, y, step_valid, view_valid):
        s_ = self.spec
        b = y.shape[0]
        s = y.shape[1] // s_.tokens_per_step
        y = y.reshape(b, s, s_.tokens_per_step, -1)
        vn = s_.views * s_.tokens_per_view
        visual = y[:, :, :vn].reshape(b, s, s_.views, s_.tokens_per_view, -1)
        valid = view_valid & step_valid[:, :, None]
        nxt = self.future_visual_proj(self.out_visual_norm(visual))
        nxt = nxt * valid[..., None, None].to(nxt.dtype)
        action = self.action_proj(self.out_action_norm(y[:, :, vn + 1]))
        action = action * step_valid[..., None].to(action.dtype)
        per_view = action[:, :, None, :] * valid[..., None].to(action.dtype)
        proprio = self.future_proprio_proj(self.out_proprio_norm(y[:, :, vn]))
        return {
            "next_tokens": nxt.float(),
            "action_tokens": per_view.float(),
            "next_proprio": proprio.float(),
        }

    def forward_steps(
        self, tokens, proprio, prev_actions, step_valid, view_valid, language: Language,
        first_step: int = 0, cache: KV | None = None,
    ):  # fmt: skip
        """S step blocks placed at steps ``first_step .. first_step + S - 1``.

        Args:
          tokens: (B, S, V, N, D) split tokens; proprio: (B, S, P) normalised;
          prev_actions: (B, S, C, A) normalised; step_valid: (B, S) bool with the
            first step valid; view_valid: (B, S, V) bool.
          language: :meth:`language_state` of the episode.
          cache: K/V of earlier steps (attended, not recomputed).

        Returns:
          (dict ``next_tokens`` (B, S, V, N, D), ``action_tokens`` (B, S, V, D),
          ``next_proprio`` (B, S, P); KV of the processed tokens).
        """
        s_ = self.spec
        s = tokens.shape[1]
        dev = tokens.device
        x, keep = self.embed_steps(tokens, proprio, prev_actions, step_valid, view_valid)
        pos = torch.cat([step_positions(s_.views, s_.grid, first_step + t) for t in range(s)])
        cos, sin = self._rope(pos.to(dev))
        steps = first_step + torch.arange(s, device=dev).repeat_interleave(s_.tokens_per_step)
        prefix = concat_kv([language.prefix, cache])
        y, ks, vs = self._run(x, cos, sin, steps, keep, prefix, language.cross)
        return self.heads(y, step_valid, view_valid), KV(ks, vs, steps, keep)
