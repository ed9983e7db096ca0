"""GAM: the Geometric Action Model policy on a DA3 backbone.

Example (training)::

    import functools, jax
    from gam_jax.models import gam

    cfg = gam.get_config("gam-small")
    params = gam.init(cfg, jax.random.key(0))
    loss_fn = functools.partial(gam.loss, config=cfg)      # (params, batch, rng)
    (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch, rng)
    mask = gam.trainable_mask(params, cfg)                  # for optax.masked
    labels = gam.lr_labels(params, cfg)                     # backbone / head / frozen

``batch`` is a batched model-stage sample of :mod:`gam_jax.batch` (language as cached T5
embeddings). :class:`GAM` exposes the pieces (``encode``, ``predict``, ``decode``,
``actions``, ``forward``); :mod:`gam_jax.policy` runs rollouts.
"""

from gam_jax.models.gam.config import (
    CONFIG_NAMES,
    ActionHeadConfig,
    GAMConfig,
    LossConfig,
    PredictorConfig,
    get_config,
)
from gam_jax.models.gam.freeze import lr_labels, stop_frozen, trainable_mask
from gam_jax.models.gam.model import (
    GAM,
    init,
    loss,
    param_counts,
    stack_blocks,
    unstack_blocks,
)

__all__ = [
    "CONFIG_NAMES",
    "GAM",
    "ActionHeadConfig",
    "GAMConfig",
    "LossConfig",
    "PredictorConfig",
    "get_config",
    "init",
    "loss",
    "lr_labels",
    "param_counts",
    "stack_blocks",
    "stop_frozen",
    "trainable_mask",
    "unstack_blocks",
]
