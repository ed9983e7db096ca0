"""The causal future predictor g_phi (reference ``GAMFuturePredictor``).

Sequence: ``[language (prefix mode) | step 0 | step 1 | ...]``, each step block
``[view 0 tokens (cls, registers, patches) .. view V-1 tokens | proprio | prev-action]``.
Attention is block-causal from per-token step ids (language = -1): language sees only
language, a step token sees all language and every token of steps <= its own.

For every step s the predictor emits the next-frame split tokens of each view, a
next-proprio estimate and the action token (read from the prev-action slot, copied to
each view). Invalid views (``view_valid`` False) and steps (``step_valid`` False) are
zeroed at the input and after every block and removed as keys; outputs there are zero.

Language is always processed first and on its own: its keys/values per layer depend only
on the instruction, so the same :meth:`Predictor.forward_steps` serves training (all
steps at once), and the policy (language K/V cached per episode, earlier steps' K/V
cached while the context window fills).

Shapes: B batch, S steps, V views, N = 1 + registers + P tokens per view, D backbone
width, W predictor width, L language tokens, E language width, Tstep = V*N + 2.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from gam_jax.models.da3.remat import remat
from gam_jax.models.gam import rope
from gam_jax.models.gam.blocks import Block
from gam_jax.models.gam.config import GAMConfig, PredictorConfig
from gam_jax.models.gam.embeddings import (
    TYPE_ACTION,
    TYPE_CLS,
    TYPE_PATCH,
    TYPE_PROPRIO,
    TYPE_REGISTER,
    InProj,
    LanguageEmbed,
    TokenMLP,
    embed_init,
)
from gam_jax.models.gam.layers import RMSNorm
from gam_jax.nn.sharding import constrain


class KV(NamedTuple):
    """Keys/values of earlier tokens, one (k, v) pair per block.

    k, v: lists of (B, T, heads, head_dim); steps: (T,) int step ids; valid: (B, T) bool.
    """

    k: list
    v: list
    steps: jax.Array
    valid: jax.Array


class Language(NamedTuple):
    """Per-episode language state: prefix K/V (prefix mode) or cross-attention K/V."""

    prefix: KV | None
    cross: list | None  # per block (k, v, keep)


def _concat_kv(parts: list[KV]) -> KV | None:
    parts = [p for p in parts if p is not None]
    if not parts:
        return None
    if len(parts) == 1:
        return parts[0]
    n = len(parts[0].k)
    return KV(
        k=[jnp.concatenate([p.k[i] for p in parts], axis=1) for i in range(n)],
        v=[jnp.concatenate([p.v[i] for p in parts], axis=1) for i in range(n)],
        steps=jnp.concatenate([p.steps for p in parts]),
        valid=jnp.concatenate([p.valid for p in parts], axis=1),
    )


@functools.cache
def _remat_layer(c: PredictorConfig):
    """Block.layer as a pure function of one block's params under ``c.remat``: the whole
    block (projections, attention, FFN) is one checkpointed call. A function of params
    rather than a lifted Linen transform, so its recomputation can be pinned after the
    cotangent (gam_jax.models.da3.remat). Without differentiation (the policy's cached
    pass) it costs nothing."""
    block = Block(c, parent=None)  # a free module, not a submodule of the caller

    def layer(params, *args):
        return block.apply({"params": params}, *args, method=Block.layer)

    return remat(layer, c.remat)


class Predictor(nn.Module):
    config: GAMConfig

    def setup(self):
        g = self.config
        c = g.predictor
        self.in_proj = InProj(c.width, c.in_proj_eps, c.dtype)
        self.type_embed = self.param("type_embed", embed_init, (5, c.width))
        if c.use_language:
            self.language = LanguageEmbed(c)
        self.proprio_proj = TokenMLP(c.width, c.dtype)
        self.action_proj = TokenMLP(c.width, c.dtype)
        self.blocks = [Block(c, name=f"blocks_{i}") for i in range(c.depth)]
        out_init = nn.initializers.normal(0.02)
        dt = jnp.dtype(c.dtype)
        self.out_visual_norm = RMSNorm(c.norm_eps)
        self.out_action_norm = RMSNorm(c.norm_eps)
        self.out_proprio_norm = RMSNorm(c.norm_eps)
        self.visual_out = nn.Dense(g.backbone.width, dtype=dt, kernel_init=out_init)
        self.action_out = nn.Dense(g.backbone.width, dtype=dt, kernel_init=out_init)
        self.proprio_out = nn.Dense(g.proprio_dim, dtype=dt, kernel_init=out_init)

    # ----------------------------------------------------------------- embeddings
    def _token_types(self) -> np.ndarray:
        n_reg = self.config.predictor.num_register_tokens
        types = np.full(self.config.tokens_per_view, TYPE_PATCH)
        types[0] = TYPE_CLS
        types[1 : 1 + n_reg] = TYPE_REGISTER
        return types

    def embed_steps(self, tokens, proprio, prev_actions, step_valid, view_valid):
        """Step blocks -> x (B, S*Tstep, W) and keep (B, S*Tstep) bool.

        tokens (B, S, V, N, D); proprio (B, S, P); prev_actions (B, S, C, A);
        step_valid (B, S) bool; view_valid (B, S, V) bool.
        """
        g = self.config
        b, s, v, n, d = tokens.shape
        if (v, n, d) != (g.views, g.tokens_per_view, g.backbone.width):
            raise ValueError(
                f"predictor tokens have shape {tuple(tokens.shape)}, expected "
                f"(B, S, {g.views}, {g.tokens_per_view}, {g.backbone.width})"
            )
        dt = jnp.dtype(g.predictor.dtype)
        type_embed = self.type_embed.astype(dt)
        ctx = self.in_proj(tokens.astype(dt)) + type_embed[jnp.asarray(self._token_types())]
        ctx = ctx * view_valid[..., None, None].astype(dt)
        ctx = ctx.reshape(b, s, v * n, -1)
        # Inputs switched off by the config are zeros here, in training and at inference.
        if not g.proprio_input:
            proprio = jnp.zeros_like(proprio)
        if not g.prev_action_input:
            prev_actions = jnp.zeros_like(prev_actions)
        prop = self.proprio_proj(proprio.astype(dt)) + type_embed[TYPE_PROPRIO]
        act = self.action_proj(prev_actions.reshape(b, s, -1).astype(dt)) + type_embed[TYPE_ACTION]
        x = jnp.concatenate([ctx, prop[:, :, None], act[:, :, None]], axis=2)
        x = x * step_valid[:, :, None, None].astype(dt)
        keep = jnp.concatenate(
            [jnp.repeat(view_valid, n, axis=2), jnp.ones((b, s, 2), bool)], axis=2
        )
        keep = keep & step_valid[:, :, None]
        return x.reshape(b, s * g.tokens_per_step, -1), keep.reshape(b, -1)

    # ------------------------------------------------------------------ the stack
    def _run(self, x, cos, sin, steps, keep, prefix: KV | None, cross: list | None):
        """Runs every block on x (B, T, W); returns y and the new tokens' KV lists."""
        ks, vs = [], []
        for i, blk in enumerate(self.blocks):
            pre = None
            if prefix is not None:
                pre = (prefix.k[i], prefix.v[i], prefix.steps, prefix.valid)
            args = (x, cos, sin, steps, keep, pre, None if cross is None else cross[i])
            if self.config.predictor.remat == "none" or self.is_initializing():
                x, k, v = blk.layer(*args)
            else:
                x, k, v = _remat_layer(self.config.predictor)(blk.variables["params"], *args)
            x = constrain(x)  # block boundary: batch axes of the trainer's mesh, if any
            ks.append(k)
            vs.append(v)
        return x, ks, vs

    def _rope(self, positions):
        c = self.config.predictor
        return rope.cos_sin(positions, c.head_dim, c.rope_theta, c.rope_mults)

    def language_state(self, emb: jax.Array | None, mask: jax.Array | None) -> Language:
        """Per-episode language state from T5 states (B, L, E) and mask (B, L) bool."""
        c = self.config.predictor
        if not c.use_language:
            return Language(prefix=None, cross=None)
        if emb is None or mask is None:
            raise ValueError("the predictor uses language: pass language_emb and language_mask")
        mask = jnp.asarray(mask).astype(bool)
        tokens = self.language(jnp.asarray(emb), mask)
        if c.language_mode == "prefix":
            keep = mask if c.mask_language_padding else jnp.ones(mask.shape, bool)
            steps = jnp.full((c.language_len,), -1, jnp.int32)
            cos, sin = self._rope(rope.language_positions(c.language_len, self.config.views))
            _, ks, vs = self._run(tokens, cos, sin, steps, keep, None, None)
            return Language(prefix=KV(ks, vs, steps, keep), cross=None)
        # Cross-attention: a row with no valid token keeps its first token (reference).
        keep = mask.at[:, 0].set(mask[:, 0] | ~mask.any(axis=1))
        cross = []
        for blk in self.blocks:
            k, v = blk.language_kv(tokens)
            cross.append((k, v, keep))
        return Language(prefix=None, cross=cross)

    # ---------------------------------------------------------------------- heads
    def heads(self, y, step_valid, view_valid):
        """Final hidden states (B, S*Tstep, W) -> the predictor outputs (see __call__)."""
        g = self.config
        b = y.shape[0]
        s = y.shape[1] // g.tokens_per_step
        y = y.reshape(b, s, g.tokens_per_step, -1)
        vn = g.views * g.tokens_per_view
        visual = y[:, :, :vn].reshape(b, s, g.views, g.tokens_per_view, -1)
        valid = view_valid & step_valid[:, :, None]
        next_tokens = self.visual_out(self.out_visual_norm(visual))
        next_tokens = next_tokens * valid[..., None, None].astype(next_tokens.dtype)
        action = self.action_out(self.out_action_norm(y[:, :, vn + 1]))
        action = action * step_valid[..., None].astype(action.dtype)
        per_view = action[:, :, None, :] * valid[..., None].astype(action.dtype)
        proprio = self.proprio_out(self.out_proprio_norm(y[:, :, vn]))
        return {
            "next_tokens": next_tokens.astype(jnp.float32),
            "action_token": action.astype(jnp.float32),
            "action_tokens": per_view.astype(jnp.float32),
            "next_proprio": proprio.astype(jnp.float32),
        }

    # -------------------------------------------------------------------- forward
    def forward_steps(
        self,
        tokens,
        proprio,
        prev_actions,
        step_valid,
        view_valid,
        language: Language,
        first_step=0,
        cache: KV | None = None,
    ):
        """Runs S step blocks placed at steps ``first_step .. first_step + S - 1``.

        Args:
          tokens, proprio, prev_actions, step_valid, view_valid: see :meth:`embed_steps`.
          language: :meth:`language_state` of the episode.
          first_step: step index of the first block (a traced int in the policy).
          cache: K/V of earlier steps (their tokens are attended, not recomputed).

        Returns:
          (outputs of :meth:`heads`, KV of the processed tokens).
        """
        g = self.config
        s = tokens.shape[1]
        x, keep = self.embed_steps(tokens, proprio, prev_actions, step_valid, view_valid)
        first_step = jnp.asarray(first_step, jnp.int32)
        positions = rope.sequence_positions(
            s, g.views, g.grid, 1 + g.predictor.num_register_tokens
        )  # (S * tokens_per_step, 4), t = 0..S-1
        # Time positions count from the first valid step of each sample, so a window with
        # leading padding (the data's episode start) is placed like the policy's filling
        # window: its first real step at t = 0. Step ids (the mask) need no shift.
        lead = jnp.argmax(step_valid, axis=1).astype(jnp.int32)  # 0 if all valid
        shift = (first_step - lead)[:, None, None] * jnp.array([1, 0, 0, 0], jnp.int32)
        positions = positions[None] + shift  # (B, S * tokens_per_step, 4): only t moves
        cos, sin = self._rope(positions)
        steps = first_step + jnp.asarray(np.repeat(np.arange(s), g.tokens_per_step), jnp.int32)
        prefix = _concat_kv([language.prefix, cache])
        y, ks, vs = self._run(x, cos, sin, steps, keep, prefix, language.cross)
        return self.heads(y, step_valid, view_valid), KV(ks, vs, steps, keep)

    def __call__(
        self,
        tokens,
        proprio,
        prev_actions,
        language_emb=None,
        language_mask=None,
        step_valid=None,
        view_valid=None,
    ) -> dict[str, Any]:
        """Training forward over S context steps.

        Args:
          tokens: (B, S, V, N, D) split tokens of the context frames.
          proprio: (B, S, P) normalised proprio.
          prev_actions: (B, S, C, A) normalised previous chunks.
          language_emb, language_mask: (B, L, E) T5 states and (B, L) bool.
          step_valid: (B, S) bool, default all True.
          view_valid: (B, S, V) bool, default all True.

        Returns dict: ``next_tokens`` (B, S, V, N, D), ``action_token`` (B, S, D),
        ``action_tokens`` (B, S, V, D) per-view copies, ``next_proprio`` (B, S, P).
        """
        b, s, v = tokens.shape[:3]
        if step_valid is None:
            step_valid = jnp.ones((b, s), bool)
        if view_valid is None:
            view_valid = jnp.ones((b, s, v), bool)
        language = self.language_state(language_emb, language_mask)
        out, _ = self.forward_steps(
            tokens,
            proprio,
            prev_actions,
            step_valid.astype(bool),
            view_valid.astype(bool),
            language,
        )
        return out
