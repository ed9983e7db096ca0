"""One training step: loss, gradients of the trainable params, AdamW, non-finite guard.

:func:`make_step` returns the pure step function; :func:`jit_step` compiles it with
explicit shardings (state in, state out, donated) for a mesh. The step never applies an
update computed from a non-finite loss or gradient: the state is kept as it was and
``metrics["finite"]`` is False; the trainer then stops (or counts a skip).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
import optax

from gam_jax.batch import FIELDS, MODEL_FIELDS, OPTIONAL
from gam_jax.models.gam import GAM, GAMConfig
from gam_jax.nn import sharding as nn_sharding
from gam_jax.train.sharding import BATCH_AXES
from gam_jax.train.state import TrainState, merge

MODEL_KEYS = frozenset(FIELDS) | frozenset(MODEL_FIELDS)


def model_batch(batch: Mapping, model_config: GAMConfig | None = None) -> dict:
    """The keys of a batch the model reads (drops host-only and bookkeeping keys, and the
    depth keys when the model's depth loss is off)."""
    keys = MODEL_KEYS
    if model_config is not None and model_config.loss.lambda_depth == 0:
        keys = keys - OPTIONAL
    return {k: v for k, v in batch.items() if k in keys}


def make_step(model_config: GAMConfig, optimizer: optax.GradientTransformation, mesh=None):
    """``step(state, batch) -> (state, metrics)``; batch in the model stage layout.

    With ``mesh``, activations at block boundaries are constrained to be sharded over
    every device along their batch dimension (:mod:`gam_jax.nn.sharding`).
    """
    model = GAM(model_config)

    def step(state: TrainState, batch: Mapping) -> tuple[TrainState, dict]:
        key, sub = jax.random.split(jax.random.wrap_key_data(state.rng))

        def loss_fn(trainable):
            if mesh is None:
                return model.loss(merge(trainable, state.frozen), batch, sub)
            with nn_sharding.batch_axes(mesh, BATCH_AXES):
                return model.loss(merge(trainable, state.frozen), batch, sub)

        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        grad_norm = optax.tree.norm(grads)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)

        def keep(new, old):
            return jax.tree_util.tree_map(lambda n, o: jnp.where(finite, n, o), new, old)

        new = state.replace(
            step=state.step + 1,
            params=keep(params, state.params),
            opt_state=keep(opt_state, state.opt_state),
            rng=jax.random.key_data(key),
            skipped=state.skipped + (~finite).astype(jnp.int32),
        )
        metrics = {**metrics, "grad_norm": grad_norm, "finite": finite}
        return new, metrics

    return step


def jit_step(step_fn, state_shardings, batch_sharding, metrics_sharding):
    """The step compiled with explicit shardings; the input state is donated."""
    return jax.jit(
        step_fn,
        in_shardings=(state_shardings, batch_sharding),
        out_shardings=(state_shardings, metrics_sharding),
        donate_argnums=(0,),
    )
