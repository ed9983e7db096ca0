"""AdamW with per-group learning rates, over the trainable parameters only.

One Adam state for the whole trainable tree (its paths end in the parameter's path, so
the sharding rules of the parameter apply to it), decoupled weight decay, then a
per-group learning rate: ``lr * lr_mult_<group> * schedule(step)``.
"""

from __future__ import annotations

import optax

from gam_jax.train.config import OptimConfig

GROUPS = ("backbone", "predictor", "action_head")


def schedule(cfg: OptimConfig, total_steps: int):
    """The unit-peak multiplier of the learning rate as a function of the step."""
    warm = cfg.warmup_steps
    if cfg.schedule == "cosine":
        return optax.warmup_cosine_decay_schedule(
            init_value=0.0 if warm else 1.0,
            peak_value=1.0,
            warmup_steps=warm,
            decay_steps=max(total_steps, warm + 1),
            end_value=cfg.final_lr_fraction,
        )
    if warm:
        return optax.join_schedules(
            [optax.linear_schedule(0.0, 1.0, warm), optax.constant_schedule(1.0)], [warm]
        )
    return optax.constant_schedule(1.0)


def group_lr(cfg: OptimConfig, group: str) -> float:
    return cfg.lr * getattr(cfg, f"lr_mult_{group}")


def make(cfg: OptimConfig, group_labels, total_steps: int) -> optax.GradientTransformation:
    """The optimizer; ``group_labels`` is the trainable tree with a group name per leaf."""
    sched = schedule(cfg, total_steps)
    per_group = {
        g: optax.scale_by_learning_rate(lambda step, g=g: group_lr(cfg, g) * sched(step))
        for g in GROUPS
    }
    parts = []
    if cfg.clip_norm > 0:
        parts.append(optax.clip_by_global_norm(cfg.clip_norm))
    parts.append(optax.scale_by_adam(b1=cfg.b1, b2=cfg.b2, eps=cfg.eps))
    if cfg.weight_decay > 0:
        parts.append(optax.add_decayed_weights(cfg.weight_decay))
    parts.append(optax.multi_transform(per_group, group_labels))
    return optax.chain(*parts)


def learning_rates(cfg: OptimConfig, total_steps: int, step: int) -> dict[str, float]:
    """Each group's learning rate at ``step`` (for logging)."""
    s = float(schedule(cfg, total_steps)(step))
    return {g: group_lr(cfg, g) * s for g in GROUPS}
