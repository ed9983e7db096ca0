"""Activation sharding constraints, set by the trainer and read by the models.

Models call :func:`constrain` on activations at block boundaries; it pins their leading
(batch-like) dimension to the mesh axes the trainer declared with :func:`batch_axes`, so
XLA's propagation cannot drift into layouts that all-gather activations inside a block.
Outside such a context (inference, tests, one device) it does nothing.
"""

from __future__ import annotations

import contextlib
import contextvars

import jax
from jax.sharding import NamedSharding, PartitionSpec

_CURRENT: contextvars.ContextVar = contextvars.ContextVar("gam_jax_batch_axes", default=None)


@contextlib.contextmanager
def batch_axes(mesh, axes: tuple[str, ...]):
    """Inside this context (while tracing), :func:`constrain` shards dim 0 over ``axes``."""
    token = _CURRENT.set((mesh, tuple(axes)))
    try:
        yield
    finally:
        _CURRENT.reset(token)


def constrain(x: jax.Array) -> jax.Array:
    """``x`` with its first dimension sharded over the declared batch axes (if any and if
    that dimension divides evenly); other dimensions replicated."""
    cur = _CURRENT.get()
    if cur is None or x.ndim == 0:
        return x
    mesh, axes = cur
    n = 1
    for a in axes:
        n *= mesh.shape[a]
    if n == 1 or x.shape[0] % n:
        return x
    spec = PartitionSpec(axes, *([None] * (x.ndim - 1)))
    return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, spec))
