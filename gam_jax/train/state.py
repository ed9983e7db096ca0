"""The training state: trainable params (fp32 masters), frozen params (compute dtype, no
optimizer state), the optimizer state, the step and the RNG.

GAM params are nested dicts; :func:`partition` splits them by the labels of
:func:`gam_jax.models.gam.freeze.lr_labels` into a trainable and a frozen tree (each a
nested dict holding only its own leaves), :func:`merge` joins them back for the loss.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

from gam_jax.models.gam.freeze import FROZEN, HEAD, lr_labels


@flax.struct.dataclass
class TrainState:
    """Everything that changes during training (a pytree; checkpointed whole).

    Attributes:
      step: int32 scalar, optimizer steps taken.
      params: trainable params, float32 (nested dict).
      frozen: frozen params in their storage dtype (nested dict).
      opt_state: optimizer state over ``params``.
      rng: uint32 (2,) raw key data of the step RNG.
      skipped: int32 scalar, updates skipped for non-finite values.
    """

    step: jax.Array
    params: Any
    frozen: Any
    opt_state: Any
    rng: jax.Array
    skipped: jax.Array


def _split(tree: Mapping, labels: Mapping, keep) -> dict:
    out = {}
    for k, v in tree.items():
        lab = labels[k]
        if isinstance(v, Mapping):
            sub = _split(v, lab, keep)
            if sub:
                out[k] = sub
        elif keep(lab):
            out[k] = v
    return out


def partition(params: Mapping, labels: Mapping) -> tuple[dict, dict]:
    """(trainable, frozen) nested dicts of ``params`` by ``labels`` (same structure)."""
    return (
        _split(params, labels, lambda lab: lab != FROZEN),
        _split(params, labels, lambda lab: lab == FROZEN),
    )


def merge(a: Mapping, b: Mapping) -> dict:
    """Deep union of two nested dicts with disjoint leaves."""
    out = dict(a)
    for k, v in b.items():
        if k in out:
            if not (isinstance(out[k], Mapping) and isinstance(v, Mapping)):
                raise ValueError(f"merge: key {k!r} is a leaf in both trees")
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def group_labels(params: Mapping, model_config) -> dict:
    """Labels per leaf: ``backbone`` / ``predictor`` / ``action_head`` / ``frozen``."""
    labels = lr_labels(params, model_config)

    def group(path, lab):
        return path[0].key if lab == HEAD else lab

    return jax.tree_util.tree_map_with_path(group, labels)


def cast_tree(tree, dtype):
    """Floating leaves of ``tree`` cast to ``dtype`` (arrays or ShapeDtypeStructs)."""
    dtype = jnp.dtype(dtype)

    def one(x):
        if not jnp.issubdtype(x.dtype, jnp.floating):
            return x
        if isinstance(x, jax.ShapeDtypeStruct):
            return jax.ShapeDtypeStruct(x.shape, dtype, sharding=getattr(x, "sharding", None))
        return x.astype(dtype)

    return jax.tree_util.tree_map(one, tree)


def create(
    params: Mapping, model_config, optimizer: optax.GradientTransformation, rng, frozen_dtype
) -> TrainState:
    """A fresh state from full GAM params (works on arrays and under ``jax.eval_shape``)."""
    labels = group_labels(params, model_config)
    trainable, frozen = partition(params, labels)
    trainable = cast_tree(trainable, jnp.float32)
    frozen = cast_tree(frozen, frozen_dtype)
    return TrainState(
        step=jnp.zeros((), jnp.int32),
        params=trainable,
        frozen=frozen,
        opt_state=optimizer.init(trainable),
        rng=jax.random.key_data(rng) if jnp.issubdtype(rng.dtype, jax.dtypes.prng_key) else rng,
        skipped=jnp.zeros((), jnp.int32),
    )


def full_params(state: TrainState) -> dict:
    """The whole GAM params tree of a state (trainable and frozen)."""
    return merge(state.params, state.frozen)


def trainable_labels(params: Mapping, model_config) -> dict:
    """The group label tree of the trainable params alone (the optimizer's labels)."""
    labels = group_labels(params, model_config)
    return partition(labels, labels)[0]
