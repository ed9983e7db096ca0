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
import jax.numpy as jnp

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


def remat(fn: Callable, name: str, *, in_scan: bool = False) -> Callable:
    """``fn`` under ``jax.checkpoint`` with the named policy (``"none"``: ``fn`` itself).

    Outside a scan the recomputation is also made to depend on the output's cotangent
    (:func:`after_cotangent`). Without that XLA is free to run it early, merged with
    the forward pass or hoisted to the start of the backward pass, and on CPU it does:
    a plain ``jax.checkpoint`` per block (optimization barriers included) leaves the
    compiled temporaries unchanged. Inside ``lax.scan`` bodies (``in_scan``) the loop
    already orders the recomputation, and ``prevent_cse=False`` is jax's advice there.
    """
    if name == "none":
        return fn
    ck = jax.checkpoint(fn, policy=checkpoint_policy(name), prevent_cse=not in_scan)
    return ck if in_scan else after_cotangent(ck)


def after_cotangent(fn: Callable) -> Callable:
    """``fn`` whose backward pass (its remat recomputation included) needs the cotangent
    of its output before it can start.

    The pullback's residuals (saved activations, inputs, weights) get ``+ 0 * g[0]``,
    the first element of the output cotangent: XLA does not fold a float times zero
    (NaN semantics), so the dependency survives every pass, unlike an optimization
    barrier. The add fuses into the residuals' first use. A non-finite g[0] makes the
    block's gradients NaN (they would be non-finite anyway). Reverse mode only
    (``jax.jvp`` through it is refused). Arguments: pytrees of arrays; ints and bools get
    float0 cotangents.
    """

    @jax.custom_vjp
    def f(*args):
        return fn(*args)

    def fwd(*args):
        return jax.vjp(fn, *args)  # (output, pullback): its leaves are the residuals

    def bwd(pullback, g):
        zero = jax.tree.leaves(g)[0].ravel()[0] * 0

        def tie(x):
            if jnp.issubdtype(x.dtype, jnp.floating):
                return x + zero.astype(x.dtype)
            return x

        return jax.tree.map(tie, pullback)(g)

    f.defvjp(fwd, bwd)
    return f
