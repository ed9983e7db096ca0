"""The policy's pure, jittable step: one observation in, one normalised action chunk out.

Window semantics are those of training and of the reference rollout: the predictor sees
the last ``min(t + 1, H)`` steps, placed at steps ``0 .. n-1``; the action executed is the
refine-path chunk of the newest step.

* Language: its keys/values (prefix mode) or cross-attention K/V depend only on the
  instruction; :func:`language_state` computes them once per episode.
* While the window fills (t < H), each step runs the predictor on the new step block only,
  against the cached language K/V and the cached K/V of earlier steps (block-causal:
  earlier steps never attend to later ones, so their K/V and outputs stay valid); the new
  K/V are written into a fixed-size cache.
* Once the window slides (t >= H), every retained step loses the dropped oldest step
  from its context, so all hidden states change: the step re-runs the predictor over the
  window (language still cached; shallow tokens of past frames are cached, so the DA3
  encoder runs once per frame).

The DA3 deep blocks always run over the H window slots with unfilled slots masked
(``slot_valid``). Shapes are static (N environments, H slots), so the step compiles once.
State is a plain dict pytree (see :func:`init_state`).

With ``decode_horizon`` D (the reference evaluator's rollout), a window of n < D steps is
first extended by D - n imagined steps, as the reference does: the deep pass decodes the
current predicted sequence, the last slot's action chunk becomes the imagined step's
previous action, its predicted tokens and proprio its observation, and the predictor
re-runs over the last H steps of observed + imagined history; the deep pass then decodes
all D steps and the action is read at the newest observed slot (n - 1). One branch per
window length n (``lax.switch``), each with static shapes.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gam_jax.models.gam import GAM
from gam_jax.models.gam.predictor import KV, Language, Predictor


def language_state(model: GAM, params: dict, emb, mask) -> Language:
    """Per-episode language state from T5 states (N, L, E) and mask (N, L)."""
    return model.predictor.apply(
        {"params": params["predictor"]}, emb, mask, method=Predictor.language_state
    )


def init_state(model: GAM, language: Language, num_envs: int, history: int) -> dict:
    """Empty episode state for ``num_envs`` environments and an H = ``history`` window."""
    g = model.config
    c = g.predictor
    n, h = num_envs, history
    tps = g.tokens_per_step
    dt = jnp.dtype(c.dtype)
    kv_shape = (n, h * tps, c.heads, c.head_dim)
    cache = KV(
        k=[jnp.zeros(kv_shape, dt) for _ in range(c.depth)],
        v=[jnp.zeros(kv_shape, dt) for _ in range(c.depth)],
        steps=jnp.asarray(np.repeat(np.arange(h), tps), jnp.int32),
        valid=jnp.zeros((n, h * tps), bool),
    )
    tok = (n, h, g.views, g.tokens_per_view, g.backbone.width)
    return {
        "t": jnp.zeros((), jnp.int32),
        "tokens": jnp.zeros(tok, jnp.float32),
        "proprio": jnp.zeros((n, h, g.proprio_dim), jnp.float32),
        "prev": jnp.zeros((n, h, g.chunk, g.action_dim), jnp.float32),
        "view": jnp.zeros((n, h, g.views), bool),
        "pred_tokens": jnp.zeros(tok, jnp.float32),
        "pred_action": jnp.zeros((n, h, g.views, g.backbone.width), jnp.float32),
        "pred_proprio": jnp.zeros((n, h, g.proprio_dim), jnp.float32),
        "last_action": jnp.zeros((n, g.chunk, g.action_dim), jnp.float32),
        "language": language,
        "cache": cache,
    }


def _set_slot(x: jax.Array, value: jax.Array, slot) -> jax.Array:
    """x (N, H, ...) with x[:, slot] = value (N, ...); slot may be traced."""
    idx = (0, slot) + (0,) * (x.ndim - 2)
    return jax.lax.dynamic_update_slice(x, value[:, None].astype(x.dtype), idx)


def _push(x: jax.Array, value: jax.Array) -> jax.Array:
    """Drops the oldest slot of x (N, H, ...) and appends value (N, ...)."""
    return jnp.concatenate([x[:, 1:], value[:, None].astype(x.dtype)], axis=1)


def _predict(model, params, state, first_step, cache, tokens, proprio, prev, view):
    n, s = tokens.shape[:2]
    return model.predictor.apply(
        {"params": params["predictor"]},
        tokens,
        proprio,
        prev,
        jnp.ones((n, s), bool),
        view,
        state["language"],
        first_step,
        cache,
        method=Predictor.forward_steps,
    )


def _grow(model, params, state, z, proprio, view):
    """t < H: the new step at slot t, against the cached K/V of slots < t."""
    t = state["t"]
    prev = state["last_action"]
    out, kv = _predict(
        model,
        params,
        state,
        t,
        state["cache"],
        z[:, None],
        proprio[:, None],
        prev[:, None],
        view[:, None],
    )
    cache = state["cache"]
    off = t * model.config.tokens_per_step
    cache = KV(
        k=[
            jax.lax.dynamic_update_slice(c, n, (0, off, 0, 0))
            for c, n in zip(cache.k, kv.k, strict=True)
        ],
        v=[
            jax.lax.dynamic_update_slice(c, n, (0, off, 0, 0))
            for c, n in zip(cache.v, kv.v, strict=True)
        ],
        steps=cache.steps,
        valid=jax.lax.dynamic_update_slice(cache.valid, kv.valid, (0, off)),
    )
    return {
        **state,
        "tokens": _set_slot(state["tokens"], z, t),
        "proprio": _set_slot(state["proprio"], proprio, t),
        "prev": _set_slot(state["prev"], prev, t),
        "view": _set_slot(state["view"], view, t),
        "pred_tokens": _set_slot(state["pred_tokens"], out["next_tokens"][:, 0], t),
        "pred_action": _set_slot(state["pred_action"], out["action_tokens"][:, 0], t),
        "pred_proprio": _set_slot(state["pred_proprio"], out["next_proprio"][:, 0], t),
        "cache": cache,
    }


def _slide(model, params, state, z, proprio, view):
    """t >= H: drop the oldest step, re-run the predictor over the window."""
    new = {
        "tokens": _push(state["tokens"], z),
        "proprio": _push(state["proprio"], proprio),
        "prev": _push(state["prev"], state["last_action"]),
        "view": _push(state["view"], view),
    }
    out, _ = _predict(
        model, params, state, 0, None, new["tokens"], new["proprio"], new["prev"], new["view"]
    )
    return {
        **state,
        **new,
        "pred_tokens": out["next_tokens"],
        "pred_action": out["action_tokens"],
        "pred_proprio": out["next_proprio"],
    }


def _newest_actions(model, params, state, slot):
    """The deep pass over the H slots (slots > ``slot`` masked) -> (N, C, A) at ``slot``."""
    h = state["tokens"].shape[1]
    step_valid = jnp.broadcast_to(jnp.arange(h) <= slot, state["view"].shape[:2])
    dec = model.decode(
        params, state["pred_tokens"], state["pred_action"], step_valid, state["view"]
    )
    newest = jax.lax.dynamic_index_in_dim(dec["refined_tokens"], slot, axis=1)  # (N, 1, V, D)
    view_now = jax.lax.dynamic_index_in_dim(state["view"], slot, axis=1)
    return model.actions(params, newest, view_now)[:, 0]


def _decode_actions(model, params, tokens, action_tokens, view):
    """The deep pass and action head over k valid steps -> (N, k, C, A)."""
    n, k = tokens.shape[:2]
    dec = model.decode(params, tokens, action_tokens, jnp.ones((n, k), bool), view)
    return model.actions(params, dec["refined_tokens"], view)


def _append(x: jax.Array, value: jax.Array) -> jax.Array:
    """x (N, S, ...) with value (N, ...) appended as step S."""
    return jnp.concatenate([x, value[:, None].astype(x.dtype)], axis=1)


def _imagined_actions(model, params, state, n: int, horizon: int):
    """Window of n (static) observed steps extended to ``horizon`` steps -> (N, C, A)."""
    h = state["tokens"].shape[1]
    hist = {k: state[k][:, :n] for k in ("tokens", "proprio", "prev", "view")}
    seq = {
        "tokens": state["pred_tokens"][:, :n],
        "action": state["pred_action"][:, :n],
        "proprio": state["pred_proprio"][:, :n],
        "view": state["view"][:, :n],
    }
    view_now = state["view"][:, n - 1]  # imagined steps keep the newest step's cameras
    for _ in range(horizon - n):
        decoded = _decode_actions(model, params, seq["tokens"], seq["action"], seq["view"])
        last_action = decoded[:, -1]
        hist = {
            "tokens": _append(hist["tokens"], seq["tokens"][:, -1]),
            "proprio": _append(hist["proprio"], seq["proprio"][:, -1]),
            "prev": _append(hist["prev"], last_action),
            "view": _append(hist["view"], view_now),
        }
        win = {k: v[:, -h:] for k, v in hist.items()}
        out, _ = _predict(
            model, params, state, 0, None, win["tokens"], win["proprio"], win["prev"], win["view"]
        )
        seq = {
            "tokens": _append(seq["tokens"], out["next_tokens"][:, -1]),
            "action": _append(seq["action"], out["action_tokens"][:, -1]),
            "proprio": _append(seq["proprio"], out["next_proprio"][:, -1]),
            "view": _append(seq["view"], view_now),
        }
    return _decode_actions(model, params, seq["tokens"], seq["action"], seq["view"])[:, n - 1]


PHASES = (None, "grow", "slide")


def phase_for(t: int, history: int) -> str:
    """The :func:`step` phase of step ``t`` (host-known: the steps since the reset)."""
    return "grow" if t < history else "slide"


def step(
    model: GAM,
    params: dict,
    state: dict,
    images,
    proprio,
    view,
    decode_horizon: int | None = None,
    phase: str | None = None,
):
    """One policy step.

    Args:
      model: the GAM (static).
      params: GAM params.
      state: from :func:`init_state` or a previous step.
      images: (N, V, S, S, 3) uint8.
      proprio: (N, P) normalised proprio.
      view: (N, V) bool valid views.
      decode_horizon: None = decode the window; D (static) = decode windows shorter
        than D extended by imagined steps to D (see the module docstring).
      phase: None = choose growing or sliding inside the program (``lax.cond`` on t);
        ``"grow"`` (t < H) or ``"slide"`` (t >= H), static: the caller knows t
        (:func:`phase_for`). On a GPU a ``cond`` copies its predicate to the host and
        waits for it mid-step, so the steady-state ``"slide"`` program has none.

    Returns:
      (actions (N, C, A) normalised, new state).
    """
    h = state["tokens"].shape[1]
    t = state["t"]
    z = model.encode(params, images[:, None])[:, 0]
    proprio = proprio.astype(jnp.float32)
    view = view.astype(bool)
    if phase not in PHASES:
        raise ValueError(f"step: phase must be one of {PHASES}, got {phase!r}")
    grow = functools.partial(_grow, model, params, z=z, proprio=proprio, view=view)
    slide = functools.partial(_slide, model, params, z=z, proprio=proprio, view=view)
    if phase is None:
        state = jax.lax.cond(t < h, grow, slide, state)
    else:
        state = grow(state) if phase == "grow" else slide(state)
    # Sliding, the newest step is always slot H - 1: a static slot, no switch.
    slot = h - 1 if phase == "slide" else jnp.minimum(t, h - 1)
    if decode_horizon is None:
        actions = _newest_actions(model, params, state, slot)
    else:
        branches = [
            functools.partial(_imagined_actions, model, params, n=n, horizon=decode_horizon)
            if n < decode_horizon
            else functools.partial(_newest_actions, model, params, slot=n - 1)
            for n in range(1, h + 1)
        ]
        actions = (
            branches[slot](state)
            if isinstance(slot, int)
            else jax.lax.switch(slot, branches, state)
        )
    return actions, {**state, "t": t + 1, "last_action": actions}
