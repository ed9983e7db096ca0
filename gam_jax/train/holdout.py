"""The loss of held-out episodes during training (``DataConfig.holdout``, device backend).

A behaviour-cloning policy can fit its training windows far better than it generalises
(the first hour: action loss 0.058 on its windows, 10 % success on new scenes). The loss of
the same model on windows of episodes it never trains on, logged beside the training loss,
says when it starts to memorise. The held-out batches are the same ones at every
evaluation (batch k of the held-out stream) and go through the training step's
augmentation. The same count of fixed training batches (batch k of the training stream) is
measured beside them with the same parameters and key (``holdout/train_*``), so the gap
between the two is the episodes' alone, not the logged training loss's lag or noise.
"""

from __future__ import annotations

import jax
import numpy as np

from gam_jax.models.gam import GAM
from gam_jax.train import state as state_lib
from gam_jax.train.checkpoints import abstract
from gam_jax.train.config import TrainConfig
from gam_jax.train.data import step_inputs
from gam_jax.train.precompile import Precompiled
from gam_jax.train.step import augmented

KEYS = ("loss", "loss_action", "loss_action_direct", "loss_feat", "loss_depth")


class HoldoutLoss:
    """``holdout(state) -> {"holdout/loss_action": ..., "holdout/train_loss_action": ...}``:
    the mean training-loss metrics (:data:`KEYS`) of ``cfg.log.holdout_batches`` held-out
    batches, and (``train_`` prefix) of as many fixed training batches.

    Args:
      cfg: the run's config (``data.holdout > 0``, device backend).
      loader: the run's training :class:`~gam_jax.data.device_loader.DeviceLoader`.
      language: the run's language embedder (or None), as for training batches.
      batch_sharding: the training batches' sharding.
      state, batch_spec: the train state (its params' shapes and shardings) and the train
        step's predicted batch (:func:`~gam_jax.train.precompile.predicted_batch`; the
        held-out batches are alike): with both the metrics compile in a thread from here on
        (:class:`~gam_jax.train.precompile.Precompiled`), not inside the training at the
        first evaluation (~30 s on an H100, 2026-12-24).
    """

    def __init__(
        self, cfg: TrainConfig, loader, language, batch_sharding, state=None, batch_spec=None
    ):
        self.cfg, self.language, self.sharding = cfg, language, batch_sharding
        self.loaders = {"": loader.holdout(), "train_": loader.fixed()}
        model = GAM(cfg.model)
        augment = cfg.data.augment if cfg.data.augment.on_device else None

        def metrics(params, batch):
            # A fixed key: with prev_action_drop the loss draws its drops from it.
            return model.loss(params, augmented(batch, augment), jax.random.key(0))[1]

        self._metrics = jax.jit(metrics)
        self._early = None
        if state is not None and batch_spec is not None:  # the train step donates the state
            params = abstract(state_lib.full_params(state))
            self._early = Precompiled(self._metrics, params, batch_spec, name="the held-out loss")

    def batch(self, k: int, prefix: str = "") -> dict:
        """Held-out batch ``k`` (``prefix`` "train_": fixed training batch ``k``) as the
        train step takes it (on the training sharding)."""
        loader = self.loaders[prefix]
        loader.step = k
        return step_inputs(next(loader), self.cfg, self.language, self.sharding)

    def _fn(self, batch):
        """The early executable when it fits ``batch``, else the jit."""
        if self._early is not None:
            exe = self._early.executable(batch)
            if exe is not None:
                return exe
            self._early = None  # it does not fit (logged once): the jit from now on
        return self._metrics

    def __call__(self, state) -> dict[str, float]:
        params = state_lib.full_params(state)
        out = {}
        for prefix in self.loaders:
            n = self.cfg.log.holdout_batches
            batches = [self.batch(k, prefix) for k in range(n)]
            rows = jax.device_get([self._fn(b)(params, b) for b in batches])
            out |= {f"holdout/{prefix}{k}": float(np.mean([r[k] for r in rows])) for k in KEYS}
        return out
