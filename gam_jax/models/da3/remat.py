"""Rematerialisation policies by name, shared by the DA3 blocks and the GAM predictor.

* ``"none"``: keep every activation for the backward pass (fastest, most memory).
* ``"dots_saveable"``: keep the outputs of the weight matmuls (q/k/v, projections, FFN)
  and recompute everything else, attention scores and softmax included. It is
  ``jax.checkpoint_policies.dots_with_no_batch_dims_saveable``: jax's plain
  ``dots_saveable`` would also keep the (B, heads, T, T) attention logits, which are
  batched dots and the largest buffers of the giant step.
* ``"full"``: keep only each block's input and recompute the block in the backward pass.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import jax

RematPolicy = Literal["none", "dots_saveable", "full"]
REMAT_POLICIES: tuple[str, ...] = ("none", "dots_saveable", "full")


def normalize_remat(value, where: str) -> str:
    """A remat policy name; the old boolean flag maps True -> "full", False -> "none".

    Args:
      value: a name of :data:`REMAT_POLICIES` or a bool (configs written before the
        policy names).
      where: ``Class.field`` for the error message.
    """
    if isinstance(value, bool):
        return "full" if value else "none"
    if value not in REMAT_POLICIES:
        raise ValueError(f"{where} must be one of {REMAT_POLICIES} (or a bool), got {value!r}")
    return value


def checkpoint_policy(name: str):
    """The ``policy`` argument of ``jax.checkpoint`` / ``nn.remat`` for a policy name."""
    if name == "dots_saveable":
        return jax.checkpoint_policies.dots_with_no_batch_dims_saveable
    if name == "full":
        return None  # jax.checkpoint's default: save nothing but the inputs
    raise ValueError(f"remat policy {name!r} has no checkpoint policy")


def remat(fn: Callable, name: str, *, prevent_cse: bool = True) -> Callable:
    """``fn`` under ``jax.checkpoint`` with the named policy (``"none"``: ``fn`` itself).

    ``prevent_cse=False`` is right inside ``lax.scan`` bodies (jax's advice: the scan
    already keeps XLA from merging the recomputation into the forward pass).
    """
    if name == "none":
        return fn
    return jax.checkpoint(fn, policy=checkpoint_policy(name), prevent_cse=prevent_cse)
