"""The loss of held-out episodes during training (``DataConfig.holdout``, device backend).

A behaviour-cloning policy can fit its training windows far better than it generalises
(the first hour: action loss 0.058 on its windows, 10 % success on new scenes). The loss of
the same model on windows of episodes it never trains on, logged beside the training loss,
says when it starts to memorise. The held-out batches are the same ones at every
evaluation (batch k of the held-out stream) and go through the training step's
augmentation, so the two losses differ only in the episodes.
"""

from __future__ import annotations

import jax
import numpy as np

from gam_jax.models.gam import GAM
from gam_jax.train import state as state_lib
from gam_jax.train.config import TrainConfig
from gam_jax.train.data import step_inputs
from gam_jax.train.step import augmented

KEYS = ("loss", "loss_action", "loss_action_direct", "loss_feat", "loss_depth")


class HoldoutLoss:
    """``holdout(state) -> {"holdout/loss_action": ..., ...}``: the mean training-loss
    metrics (:data:`KEYS`) of ``cfg.log.holdout_batches`` held-out batches.

    Args:
      cfg: the run's config (``data.holdout > 0``, device backend).
      loader: the run's training :class:`~gam_jax.data.device_loader.DeviceLoader`.
      language: the run's language embedder (or None), as for training batches.
      batch_sharding: the training batches' sharding.
    """

    def __init__(self, cfg: TrainConfig, loader, language, batch_sharding):
        self.cfg, self.language, self.sharding = cfg, language, batch_sharding
        self.loader = loader.holdout()
        model = GAM(cfg.model)
        augment = cfg.data.augment if cfg.data.augment.on_device else None

        def metrics(params, batch):
            # A fixed key: with prev_action_drop the loss draws its drops from it.
            return model.loss(params, augmented(batch, augment), jax.random.key(0))[1]

        self._metrics = jax.jit(metrics)

    def batch(self, k: int) -> dict:
        """Held-out batch ``k`` as the train step takes it (on the training sharding)."""
        self.loader.step = k
        return step_inputs(next(self.loader), self.cfg, self.language, self.sharding)

    def __call__(self, state) -> dict[str, float]:
        params = state_lib.full_params(state)
        rows = [self._metrics(params, self.batch(k)) for k in range(self.cfg.log.holdout_batches)]
        rows = jax.device_get(rows)
        return {f"holdout/{k}": float(np.mean([r[k] for r in rows])) for k in KEYS}
