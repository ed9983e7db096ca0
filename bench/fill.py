"""Random arrays in a target's shapes, dtypes and shardings, cheap to make at any size.

A benchmark needs finite values in the right layout, not meaningful ones. One ``jax.jit``
that draws a threefry normal for each of the ~1,200 leaves of GAM-Giant's training state
compiles for minutes (294 s on the CPU; on the GPU it was still compiling after 300 s),
and one small jit per distinct shape still took 77 s on the CPU. Here nothing compiles:
each leaf is a view of one host buffer of random values (per dtype and kind of leaf,
tiled from 1 M draws, at a random offset per leaf) ``device_put`` straight into the
leaf's sharding (a copy: leaves never alias). Never zeros where a real run has data
(zeros can run faster than real values and hide unwritten outputs), except where a fresh
optimizer state is zeros too.

    params = random_params(model.param_shapes(), "bfloat16")        # default device
    state = random_train_state(trainer.abstract_state(cfg, opt, mesh))  # target shardings

Values: kernels and other weights uniform with std 0.02 (0 mean), norm scales and
LayerScales 1 +- 0.02 (std): the residual stream of a 40-block ViT stays finite in bf16.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import ml_dtypes  # noqa: F401  (numpy's bfloat16; a JAX dependency)
import numpy as np

_SCALE_NAMES = ("scale", "ls1", "ls2", "gamma", "weight")
_TILE = 1 << 20  # distinct random values per host buffer
_STD = 0.02


def leaf_kind(path) -> str:
    """``head`` (the DPT head, kept in its own dtype) | ``scale`` | ``weight``."""
    name = jax.tree_util.keystr(path, simple=True, separator="/")
    if "da3/head" in name:
        return "head"
    if name.rsplit("/", 1)[-1] in _SCALE_NAMES:
        return "scale"
    return "weight"


class _Buffers:
    """One host buffer per (dtype, mean), sized once for the largest leaf that uses it."""

    def __init__(self, seed: int, sizes: dict[tuple, int]):
        self.rng = np.random.default_rng(seed)
        tile = (self.rng.random(_TILE, np.float32) - 0.5) * np.float32(_STD * math.sqrt(12))
        self.bufs = {
            key: _tiled(tile + np.float32(key[1]), n + _TILE, key[0]) for key, n in sizes.items()
        }

    def view(self, shape: tuple[int, ...], key: tuple) -> np.ndarray:
        off = int(self.rng.integers(0, _TILE))
        return self.bufs[key][off : off + math.prod(shape)].reshape(shape)


def _tiled(tile: np.ndarray, size: int, dtype: str) -> np.ndarray:
    """``tile`` repeated to ``size`` values in ``dtype``, by doubling copies (memcpy speed)."""
    buf = np.empty(size, dtype)
    k = min(tile.size, size)
    buf[:k] = tile[:k]
    while k < size:
        m = min(k, size - k)
        buf[k : k + m] = buf[:m]
        k += m
    return buf


def _sharding(leaf):
    return getattr(leaf, "sharding", None)


def _put(x: np.ndarray, leaf):
    return jax.device_put(x, _sharding(leaf), may_alias=False)


def random_tree(target, seed: int = 0, *, dtype=None, zeros=lambda path: False):
    """Random arrays like ``target`` (ShapeDtypeStruct or array leaves; their shardings
    are kept when they have one). Floating leaves are random by :func:`leaf_kind` (cast
    to ``dtype`` when given, except the DPT head), other leaves zeros, and so are the
    leaves whose path ``zeros(path)`` accepts."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(target)
    plan = []  # (leaf, None for zeros | buffer key)
    for path, leaf in leaves:
        if not jnp.issubdtype(leaf.dtype, jnp.floating) or zeros(path):
            plan.append((leaf, None))
            continue
        kind = leaf_kind(path)
        out_dtype = leaf.dtype if dtype is None or kind == "head" else dtype
        plan.append((leaf, (jnp.dtype(out_dtype).name, 1.0 if kind == "scale" else 0.0)))
    sizes: dict[tuple, int] = {}
    for leaf, key in plan:
        if key is not None:
            sizes[key] = max(sizes.get(key, 0), math.prod(leaf.shape))
    bufs = _Buffers(seed, sizes)
    out = []
    for leaf, key in plan:
        shape = tuple(leaf.shape)
        host = np.zeros(shape, leaf.dtype) if key is None else bufs.view(shape, key)
        out.append(_put(host, leaf))
    return jax.tree_util.tree_unflatten(treedef, out)


def random_params(shapes, dtype=None, seed: int = 0):
    """Random GAM params in ``shapes`` (``GAM.param_shapes()``), floats in ``dtype``."""
    return random_tree(shapes, seed, dtype=dtype)


def _under(name: str):
    def test(path) -> bool:
        return bool(path) and getattr(path[0], "name", getattr(path[0], "key", None)) == name

    return test


def random_train_state(target, seed: int = 0):
    """A :class:`gam_jax.train.state.TrainState` like ``target`` (abstract, with
    shardings): random params and frozen params, a fresh (zero) optimizer state, step 0,
    a fixed RNG. Each leaf is made straight into its target sharding."""
    state = random_tree(target, seed, zeros=_under("opt_state"))
    rng = np.asarray(jax.random.key_data(jax.random.key(seed)))
    return state.replace(rng=_put(rng, target.rng))
