"""Transformer blocks of the causal future predictor.

A block is pre-norm: RMS-norm -> multi-head self-attention without biases (per-head
RMS-norm on q and k, then 4-D RoPE) -> LayerScale -> residual; in ``cross_attn`` language
mode a cross-attention sub-layer to the language tokens follows; then RMS-norm -> bias-free
SwiGLU -> LayerScale -> residual. LayerScales start at zero, so a fresh block is the
identity.

Self-attention is split into :meth:`SelfAttention.project` (q, k, v of the given tokens)
and :meth:`SelfAttention.attend` (queries against any keys), so the same weights serve the
training pass (all tokens at once) and the policy's cached pass (new tokens against
cached language / earlier-step keys). Masks come from step ids (gam_jax.nn.attention).

Params per block: ``attn_norm/scale``, ``attn/{qkv, out}/kernel``,
``attn/{q_norm, k_norm}/scale``, ``attn_scale/gamma``, [``cross_norm``, ``cross_attn/{q,
kv, out}/kernel``, ``cross_attn/{q_norm, k_norm}/scale``, ``cross_scale/gamma``],
``ffn_norm/scale``, ``ffn/{w_gate, w_up, w_down}/kernel``, ``ffn_scale/gamma``.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from gam_jax.models.gam import rope
from gam_jax.models.gam.config import PredictorConfig
from gam_jax.models.gam.layers import LayerScale, RMSNorm, torch_dense
from gam_jax.nn import attention


class SelfAttention(nn.Module):
    config: PredictorConfig

    def setup(self):
        c = self.config
        dt = jnp.dtype(c.dtype)
        self.qkv = torch_dense(3 * c.width, c.width, use_bias=False, dtype=dt)
        self.out = torch_dense(c.width, c.width, use_bias=False, dtype=dt)
        self.q_norm = RMSNorm(c.norm_eps)
        self.k_norm = RMSNorm(c.norm_eps)

    def project(self, x: jax.Array, cos: jax.Array, sin: jax.Array):
        """x (B, T, W), RoPE tables (T or B,T, hd/2) -> q, k, v (B, T, heads, hd)."""
        c = self.config
        b, t, _ = x.shape
        qkv = self.qkv(x).reshape(b, t, 3, c.heads, c.head_dim)
        q, k, v = qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2]
        q = rope.apply(self.q_norm(q), cos, sin)
        k = rope.apply(self.k_norm(k), cos, sin)
        return q, k, v

    def attend(self, q, k, v, q_steps, kv_steps, key_valid) -> jax.Array:
        """Queries (B, Tq, h, d) against keys/values (B, Tk, h, d) -> (B, Tq, W).

        A query at step s sees keys at steps <= s (language is step -1) that are valid.
        """
        b, tq = q.shape[:2]
        out = attention(
            q,
            k.astype(q.dtype),
            v.astype(q.dtype),
            mask=key_valid[:, None, None, :],
            step_ids=(q_steps, kv_steps),
            implementation=self.config.attn_impl,
        )
        return self.out(out.reshape(b, tq, self.config.width))

    def __call__(self, x, cos, sin, steps, key_valid):
        q, k, v = self.project(x, cos, sin)
        return self.attend(q, k, v, steps, steps, key_valid)


class CrossAttention(nn.Module):
    """Queries from the step tokens, keys/values from the language tokens (no RoPE)."""

    config: PredictorConfig

    def setup(self):
        c = self.config
        dt = jnp.dtype(c.dtype)
        self.q = torch_dense(c.width, c.width, use_bias=False, dtype=dt)
        self.kv = torch_dense(2 * c.width, c.width, use_bias=False, dtype=dt)
        self.out = torch_dense(c.width, c.width, use_bias=False, dtype=dt)
        self.q_norm = RMSNorm(c.norm_eps)
        self.k_norm = RMSNorm(c.norm_eps)

    def context_kv(self, context: jax.Array):
        """Language tokens (B, L, W) -> k, v (B, L, heads, hd); cacheable per episode."""
        c = self.config
        b, n, _ = context.shape
        kv = self.kv(context).reshape(b, n, 2, c.heads, c.head_dim)
        return self.k_norm(kv[:, :, 0]), kv[:, :, 1]

    def __call__(self, x, k, v, keep):
        c = self.config
        b, t, _ = x.shape
        q = self.q_norm(self.q(x).reshape(b, t, c.heads, c.head_dim))
        out = attention(
            q,
            k.astype(q.dtype),
            v.astype(q.dtype),
            mask=keep[:, None, None, :],
            implementation=c.attn_impl,
        )
        return self.out(out.reshape(b, t, c.width))


class SwiGLU(nn.Module):
    config: PredictorConfig

    @nn.compact
    def __call__(self, x):
        c = self.config
        dt = jnp.dtype(c.dtype)
        gate = torch_dense(c.ffn_hidden, c.width, use_bias=False, dtype=dt, name="w_gate")(x)
        up = torch_dense(c.ffn_hidden, c.width, use_bias=False, dtype=dt, name="w_up")(x)
        return torch_dense(c.width, c.ffn_hidden, use_bias=False, dtype=dt, name="w_down")(
            jax.nn.silu(gate) * up
        )


class Block(nn.Module):
    config: PredictorConfig

    def setup(self):
        c = self.config
        self.attn_norm = RMSNorm(c.norm_eps)
        self.attn = SelfAttention(c)
        self.attn_scale = LayerScale()
        if c.use_language and c.language_mode == "cross_attn":
            self.cross_norm = RMSNorm(c.norm_eps)
            self.cross_attn = CrossAttention(c)
            self.cross_scale = LayerScale()
        self.ffn_norm = RMSNorm(c.norm_eps)
        self.ffn = SwiGLU(c)
        self.ffn_scale = LayerScale()

    def project(self, x, cos, sin):
        """q, k, v of this block's self-attention for tokens x (B, T, W)."""
        return self.attn.project(self.attn_norm(x), cos, sin)

    def finish(self, x, attn_out, cross=None):
        """Residual of the attention output, then cross-attention, then the FFN.

        ``cross``: (k, v, keep) of the language context in cross_attn mode.
        """
        x = x + self.attn_scale(attn_out)
        if cross is not None:
            k, v, keep = cross
            x = x + self.cross_scale(self.cross_attn(self.cross_norm(x), k, v, keep))
        return x + self.ffn_scale(self.ffn(self.ffn_norm(x)))

    def layer(self, x, cos, sin, steps, keep, prefix=None, cross=None):
        """The whole block as one call (what ``PredictorConfig.remat`` checkpoints).

        Args:
          x: (B, T, W) tokens; cos, sin: their RoPE tables; steps: (T,) step ids;
          keep: (B, T) bool, False tokens are zeroed at the output and removed as keys.
          prefix: optional (k, v, steps, valid) of earlier tokens: k, v (B, Tp, heads,
            hd), steps (Tp,), valid (B, Tp); attended before x's own keys.
          cross: (k, v, keep) of the language context in cross_attn mode.

        Returns:
          (y (B, T, W), k, v (B, T, heads, hd) of x's tokens).
        """
        q, k, v = self.project(x, cos, sin)
        k_all, v_all, kv_steps, kv_valid = k, v, steps, keep
        if prefix is not None:
            pk, pv, p_steps, p_valid = prefix
            k_all = jnp.concatenate([pk.astype(k.dtype), k], axis=1)
            v_all = jnp.concatenate([pv.astype(v.dtype), v], axis=1)
            kv_steps = jnp.concatenate([p_steps, steps])
            kv_valid = jnp.concatenate([p_valid, keep], axis=1)
        y = self.finish(x, self.attn.attend(q, k_all, v_all, steps, kv_steps, kv_valid), cross)
        return y * keep[..., None].astype(y.dtype), k, v

    def language_kv(self, context):
        """Cross-attention k, v of the language context (B, L, W)."""
        return self.cross_attn.context_kv(context)

    def __call__(self, x, cos, sin, steps, key_valid, cross=None):
        q, k, v = self.project(x, cos, sin)
        return self.finish(x, self.attn.attend(q, k, v, steps, steps, key_valid), cross)
