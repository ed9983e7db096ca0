"""One training step: loss, gradients of the trainable params, AdamW, non-finite guard.

:func:`make_step` returns the pure step function (which, for data made with
``AugmentConfig.on_device``, first finishes the batch's augmentation on the device:
:func:`gam_jax.data.jit_augment.apply`); :func:`jit_step` compiles it with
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
from gam_jax.data import jit_augment
from gam_jax.data.augment import AugmentConfig
from gam_jax.models.gam import GAM, GAMConfig
from gam_jax.nn import sharding as nn_sharding
from gam_jax.train.sharding import BATCH_AXES
from gam_jax.train.state import TrainState, merge

MODEL_KEYS = frozenset(FIELDS) | frozenset(MODEL_FIELDS)
# The draws of an on-device augmentation (AugmentConfig.on_device): (B,) and (B, F, V, 4).
AUG_KEYS = frozenset({"aug_angle", "aug_jitter"})


def model_batch(batch: Mapping, model_config: GAMConfig | None = None) -> dict:
    """The keys of a batch the step reads (drops host-only and bookkeeping keys, and the
    depth keys when the model's depth loss is off); an on-device augmentation's draws
    (:data:`AUG_KEYS`) stay for the step."""
    keys = MODEL_KEYS | AUG_KEYS
    if model_config is not None and model_config.loss.lambda_depth == 0:
        keys = keys - OPTIONAL
    return {k: v for k, v in batch.items() if k in keys}


def augmented(batch: Mapping, augment: AugmentConfig | None) -> Mapping:
    """``batch`` rotated and colour-jittered by its on-device draws (:data:`AUG_KEYS`), or
    as it is when it has none (traced: call inside ``jit``)."""
    if not AUG_KEYS & set(batch):
        return batch
    if augment is None:
        raise ValueError(
            "the batch carries on-device augmentation draws (aug_angle, aug_jitter) "
            "but make_step got no AugmentConfig to apply them with"
        )
    return jit_augment.apply(batch, augment)


def make_step(
    model_config: GAMConfig,
    optimizer: optax.GradientTransformation,
    mesh=None,
    augment: AugmentConfig | None = None,
):
    """``step(state, batch) -> (state, metrics)``; batch in the model stage layout.

    With ``mesh``, activations at block boundaries are constrained to be sharded over
    every device along their batch dimension (:mod:`gam_jax.nn.sharding`). ``augment``:
    the data's augmentation when it is ``on_device``; a batch carrying its draws
    (:data:`AUG_KEYS`) is then rotated and colour-jittered here, inside the jit, before
    the loss (a batch with draws and no ``augment`` is an error: the augmentation would
    silently not happen).
    """
    model = GAM(model_config)

    def step(state: TrainState, batch: Mapping) -> tuple[TrainState, dict]:
        batch = augmented(batch, augment)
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
