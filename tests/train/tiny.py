"""The trainer tests' configs: the public ``tiny`` preset (gam-tiny: a 10-block, 64-wide DA3
at 28 px, a 1-layer predictor, H 2, C 4, synthetic data; it compiles in seconds on a CPU),
with what the tests need on top of it."""

import dataclasses

from gam_jax.models import gam
from gam_jax.train import config as C


def model(depth_loss: bool = False) -> gam.GAMConfig:
    """gam-tiny, with the future-depth loss (lambda 3) when ``depth_loss``."""
    cfg = gam.get_config("gam-tiny")
    return cfg.replace(loss=dataclasses.replace(cfg.loss, lambda_depth=3.0 if depth_loss else 0.0))


def train_config(workdir, *, depth_loss: bool = False, **kw) -> C.TrainConfig:
    """The ``tiny`` preset in ``workdir``: batch 8, 4 steps, checkpoints every 2 written
    synchronously, no progress bar, no TensorBoard (overridable by ``kw``). One set of
    values for every test keeps the step's HLO the same, so the session's compilation cache
    serves them all."""
    base = C.get_config("tiny")
    changes = dict(
        workdir=str(workdir),
        model=model(depth_loss),
        checkpoint=dataclasses.replace(base.checkpoint, async_save=False),
        log=dataclasses.replace(base.log, progress=False, tensorboard=False),
    )
    changes.update(kw)
    return base.replace(**changes)
