"""The smallest GAM the trainer tests use: a 10-block, 64-wide DA3 at 28 px, a 1-layer
predictor, H 2, C 4; synthetic or fixture data. It compiles in seconds on a CPU."""

import dataclasses

from gam_jax.models import da3, gam
from gam_jax.train import config as C


def model(depth_loss: bool = False) -> gam.GAMConfig:
    bb = da3.get_config(
        "da3-small",
        width=64,
        heads=2,
        ffn_hidden=128,
        depth=10,
        alt_start=2,
        out_layers=(3, 5, 7, 9),
        head_features=16,
        head_out_channels=(8, 16, 32, 32),
    )
    bb = dataclasses.replace(bb, name="da3-tiny")
    cfg = gam.get_config("gam-small", image_size=28, history=2, chunk=4).replace(backbone=bb)
    pred = dataclasses.replace(
        cfg.predictor, width=64, depth=1, heads=2, ffn_hidden=128, language_len=8, language_dim=16
    )
    loss = dataclasses.replace(cfg.loss, lambda_depth=3.0 if depth_loss else 0.0)
    return cfg.replace(predictor=pred, loss=loss)


def train_config(workdir, *, depth_loss: bool = False, **kw) -> C.TrainConfig:
    """Synthetic data, batch 8, fp32, Adam lr 1e-3 eps 1e-3, checkpoints every 2 steps, no
    progress bar."""
    base = dict(
        name="tiny",
        workdir=str(workdir),
        model=model(depth_loss),
        source="synthetic",
        batch_size=8,
        steps=4,
        checkpoint=C.CheckpointConfig(every=2, keep=3, async_save=False),
        log=C.LogConfig(every=1, progress=False, tensorboard=False),
        # Adam eps 1e-3: its first update is ~lr * sign(g), so an eps far below the
        # gradients' round-off (|g| ~ 1e-7 on some entries) would turn reduction-order noise
        # into lr-sized differences between meshes. One value for every test also keeps the
        # step's HLO the same, so the session's compilation cache serves them all.
        optim=C.OptimConfig(lr=1e-3, eps=1e-3),
    )
    base.update(kw)
    return C.TrainConfig(**base)
