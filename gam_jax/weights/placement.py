"""Placing loaded tensors straight into their target shardings.

Loaders (:func:`gam_jax.weights.params_io.load_params`, :func:`gam_jax.weights.da3.load_da3`,
:func:`gam_jax.weights.gam_reference.load_checkpoint`) take ``shardings=``, one of

* a pytree of :class:`jax.sharding.Sharding` with the structure of the params;
* a callable ``key -> Sharding`` on the ``/``-joined param path
  (``"backbone/blocks_0/attn/qkv/kernel"``);
* one ``Sharding`` for every tensor (e.g. replicated over a mesh);
* None: every tensor on the default device (``jnp.asarray``), as before.

Each tensor then goes from the host (a memory-mapped file or a converted numpy array)
to its devices with :func:`jax.make_array_from_callback`: every device receives only its
own shard, and no device ever holds the whole tree.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Sharding = jax.sharding.Sharding
Shardings = Sharding | Mapping[str, Any] | Callable[[str], Sharding] | None


def _flat(tree: Mapping) -> dict[str, Any]:
    out = {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
        out["/".join(str(getattr(p, "key", p)) for p in path)] = leaf
    return out


def _fmt(keys, limit: int = 8) -> str:
    keys = sorted(keys)
    return f"{keys[:limit]}{' ...' if len(keys) > limit else ''}"


def lookup(shardings: Shardings, keys: Iterable[str], where: str) -> dict[str, Sharding] | None:
    """``{key: Sharding}`` for every key (None when ``shardings`` is None).

    Raises ValueError naming the keys when a pytree of shardings does not match the
    params, or when a callable returns something that is not a Sharding.
    """
    if shardings is None:
        return None
    keys = list(keys)
    if isinstance(shardings, Sharding):
        return dict.fromkeys(keys, shardings)
    if isinstance(shardings, Mapping):
        flat = _flat(shardings)
        missing, extra = set(keys) - set(flat), set(flat) - set(keys)
        if missing or extra:
            problems = []
            if missing:
                problems.append(f"no sharding for {len(missing)} param(s) {_fmt(missing)}")
            if extra:
                problems.append(f"{len(extra)} sharding(s) for no param {_fmt(extra)}")
            raise ValueError(
                f"{where}: the shardings tree does not match the params: "
                + "; ".join(problems)
                + " (build it from the same params tree, e.g. GAM(config).param_shapes())"
            )
        out = {k: flat[k] for k in keys}
    elif callable(shardings):
        out = {k: shardings(k) for k in keys}
    else:
        raise TypeError(
            f"{where}: shardings must be a Sharding, a pytree of them or a callable "
            f"key -> Sharding, got {type(shardings).__name__}"
        )
    bad = [k for k, s in out.items() if not isinstance(s, Sharding)]
    if bad:
        raise ValueError(
            f"{where}: shardings for {_fmt(bad)} are not jax.sharding.Sharding "
            f"(e.g. {type(out[bad[0]]).__name__})"
        )
    return out


def subtree(shardings: Shardings, prefix: str) -> Shardings:
    """The shardings of the params under ``prefix`` (e.g. ``"da3"`` of a GAM tree)."""
    if shardings is None or isinstance(shardings, Sharding):
        return shardings
    if isinstance(shardings, Mapping):
        if prefix not in shardings:
            raise ValueError(f"the shardings tree has no {prefix!r} entry: {sorted(shardings)}")
        return shardings[prefix]
    return lambda key: shardings(f"{prefix}/{key}")


def put(array: np.ndarray, sharding: Sharding | None, key: str, where: str) -> jax.Array:
    """One host array on its devices: each device reads only its shard of ``array``."""
    if sharding is None:
        return jnp.asarray(array)
    try:
        return jax.make_array_from_callback(
            tuple(array.shape), sharding, lambda index: np.asarray(array[index])
        )
    except Exception as e:
        raise ValueError(
            f"{where}: cannot place {key!r} (shape {tuple(array.shape)}, {array.dtype}) "
            f"with {sharding}: {type(e).__name__}: {e}"
        ) from None


def abstract(array: Any, sharding: Sharding, key: str, where: str) -> jax.ShapeDtypeStruct:
    """A ShapeDtypeStruct with ``array``'s shape and dtype on ``sharding`` (restore target)."""
    try:
        sharding.shard_shape(tuple(array.shape))  # raises if the mesh does not divide it
        return jax.ShapeDtypeStruct(tuple(array.shape), array.dtype, sharding=sharding)
    except Exception as e:
        raise ValueError(
            f"{where}: cannot place {key!r} (shape {tuple(array.shape)}, {array.dtype}) "
            f"with {sharding}: {type(e).__name__}: {e}"
        ) from None
