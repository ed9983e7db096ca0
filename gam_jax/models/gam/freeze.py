"""Which GAM params train, and with which learning rate.

Frozen (reference ``freeze_blocks_before(F)`` plus the frozen DPT head), with
``F = config.trainable_from`` (``config.freeze_blocks_before``, default ``L_s + 1``): the
DA3 patch embedding, cls token, position embedding, blocks ``0 .. F - 1`` and the whole
depth head; also the camera token and the backbone's final norm unless
``config.train_backbone_extras`` (the reference freezes every backbone parameter that is
not a block from ``F`` on). Trainable: DA3 blocks ``F ..``, the predictor and the action
head.

Freezing is applied twice: :func:`stop_frozen` puts ``stop_gradient`` on frozen leaves
inside the loss (their gradient is exactly zero), and :func:`trainable_mask` is the pytree
of bools for ``optax.masked`` / ``optax.multi_transform`` so the optimizer never touches
them (no weight decay drift either). :func:`lr_labels` gives the groups of spec Sec. 5:
``"backbone"`` (5.16e-5), ``"head"`` (predictor + action head, 5.16e-4) and ``"frozen"``.
"""

from __future__ import annotations

import jax

from gam_jax.models.da3.scan import blocks_of, scan_segments
from gam_jax.models.gam.config import GAMConfig

BACKBONE, HEAD, FROZEN = "backbone", "head", "frozen"


def _label(path, config: GAMConfig) -> str:
    keys = [getattr(k, "key", getattr(k, "name", str(k))) for k in path]
    top = keys[0]
    if top in ("predictor", "action_head"):
        return HEAD
    if top != "da3":
        raise ValueError(f"unknown GAM param group {top!r} at {'/'.join(map(str, keys))}")
    if keys[1] == "head":
        return FROZEN
    name = keys[2]
    if (blocks := blocks_of(name)) is not None:  # blocks_{i} or a scan stack
        start = config.trainable_from
        if blocks.start < start < blocks.stop:
            starts = [s.start for s in scan_segments(config.backbone)]
            raise ValueError(
                f"da3/backbone/{name} stacks blocks {blocks.start}..{blocks.stop - 1} but "
                f"training starts at block {start} inside it; with backbone.scan choose "
                f"freeze_blocks_before among the stack starts {starts}"
            )
        return BACKBONE if blocks.start >= start else FROZEN
    if name in ("camera_token", "norm") and config.train_backbone_extras:
        return BACKBONE
    return FROZEN


def lr_labels(params, config: GAMConfig):
    """Pytree of ``"backbone" | "head" | "frozen"`` labels, same structure as params."""
    return jax.tree_util.tree_map_with_path(lambda p, _: _label(p, config), params)


def trainable_mask(params, config: GAMConfig):
    """Pytree of bools (True = trained), same structure as params."""
    return jax.tree_util.tree_map_with_path(lambda p, _: _label(p, config) != FROZEN, params)


def stop_frozen(params, config: GAMConfig):
    """params with ``jax.lax.stop_gradient`` on every frozen leaf."""
    return jax.tree_util.tree_map_with_path(
        lambda p, x: jax.lax.stop_gradient(x) if _label(p, config) == FROZEN else x, params
    )
