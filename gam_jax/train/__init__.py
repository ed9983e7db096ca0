"""Pretraining and post-training of GAM on a data x FSDP mesh (see trainer.py)."""

from gam_jax.train.config import PRESET_NAMES, TrainConfig, get_config
from gam_jax.train.trainer import NonFiniteError, load_run_config, train

__all__ = [
    "PRESET_NAMES",
    "NonFiniteError",
    "TrainConfig",
    "get_config",
    "load_run_config",
    "train",
]
