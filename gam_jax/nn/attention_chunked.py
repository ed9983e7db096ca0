"""Memory-efficient exact attention: flash-style online softmax in pure JAX.

Queries are processed one block at a time (``lax.map``); inside a block a ``lax.scan`` runs
over key blocks with a running max, sum and output accumulator, so only one
(B, heads, block_q, block_k) tile of float32 logits lives at once. The backward pass is a
``custom_vjp`` that saves only q, k, v, the output and the per-row log-sum-exp and
recomputes each tile (FlashAttention-2, Dao 2023): no (Tq, Tk) probability matrix is stored
between the passes. Masks are built per tile from the ids of :class:`MaskSpec`, so GAM's
step-causal and key-valid masks never exist as (B, 1, Tq, Tk) arrays.

It runs anywhere XLA does (CPU, TPU, GPU) and matches the dense XLA path to float32
round-off, including queries that see no key (they give zeros, and zero gradients).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

# Masked logits get the most negative float32 rather than -inf: a row whose keys are all
# masked then stays finite (uniform weights) and is zeroed at the end, like the XLA path.
_NEG = float(jnp.finfo(jnp.float32).min)
DEFAULT_BLOCK = 512


class MaskSpec(NamedTuple):
    """Where a query may attend, kept in factored form (each part optional).

    dense: bool (mB, mH, mQ, mK), each dim 1 (broadcast) or full (B, heads, Tq, Tk).
    q_steps / kv_steps: int (1|B, Tq) / (1|B, Tk); a query sees keys with step <= its own.
    q_segments / kv_segments: int (1|B, Tq) / (1|B, Tk); a query sees keys of its segment.
    The mask is the AND of the parts that are given.
    """

    dense: jax.Array | None = None
    q_steps: jax.Array | None = None
    kv_steps: jax.Array | None = None
    q_segments: jax.Array | None = None
    kv_segments: jax.Array | None = None

    @property
    def empty(self) -> bool:
        return all(x is None for x in self)


def block_count(length: int, target: int) -> tuple[int, int]:
    """(number of blocks, block size) covering ``length`` with blocks of about ``target``.

    One block needs no padding; otherwise the size is rounded up to a multiple of 8 and
    spread evenly (2141 with target 512 -> 5 blocks of 432, 19 padded rows, not 419).
    """
    n = -(-length // target)
    if n == 1:
        return 1, length
    size = -(-length // n)
    return n, -(-size // 8) * 8


def _pad_to(x: jax.Array, axis: int, length: int, full: int, value) -> jax.Array:
    """Pads axis of x to ``length`` if it is a full (not broadcast) axis of size ``full``."""
    if x.shape[axis] != full or length == full:
        return x
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, length - full)
    return jnp.pad(x, widths, constant_values=value)


def _tile(x: jax.Array, axis: int, start, size: int, full: int) -> jax.Array:
    """Block [start, start + size) of a full axis; a broadcast axis (size 1) is kept."""
    if x.shape[axis] == 1 and full != 1:
        return x
    return lax.dynamic_slice_in_dim(x, start, size, axis)


def _block(start, size: int, *arrays_and_axes) -> tuple[jax.Array, ...]:
    """[start, start + size) of each (array, axis) pair."""
    return tuple(lax.dynamic_slice_in_dim(x, start, size, ax) for x, ax in arrays_and_axes)


def _sum_to(x: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Sums x over the axes where ``shape`` broadcasts (has 1), keeping dims."""
    axes = tuple(
        a for a, (n, m) in enumerate(zip(x.shape, shape, strict=True)) if m == 1 and n != 1
    )
    return x.sum(axes, keepdims=True) if axes else x


class _Geometry(NamedTuple):
    """Static tiling of a padded problem."""

    tq: int  # padded query length = nq * bq
    tk: int  # padded key length = nk * bk
    bq: int
    bk: int
    kv_len: int  # real key length; keys at positions >= kv_len are padding

    @property
    def nq(self) -> int:
        return self.tq // self.bq

    @property
    def nk(self) -> int:
        return self.tk // self.bk


def _tile_mask(spec: MaskSpec, g: _Geometry, q0, k0) -> jax.Array | None:
    """bool mask of tile (q0, k0), broadcastable to (B, heads, bq, bk), or None."""
    parts = []
    if spec.dense is not None:
        parts.append(_tile(_tile(spec.dense, 2, q0, g.bq, g.tq), 3, k0, g.bk, g.tk))
    for qs, ks, same in (
        (spec.q_steps, spec.kv_steps, False),
        (spec.q_segments, spec.kv_segments, True),
    ):
        if qs is not None:
            qt = lax.dynamic_slice_in_dim(qs, q0, g.bq, 1)[:, None, :, None]
            kt = lax.dynamic_slice_in_dim(ks, k0, g.bk, 1)[:, None, None, :]
            parts.append(kt == qt if same else kt <= qt)
    if g.tk > g.kv_len:
        parts.append((k0 + jnp.arange(g.bk) < g.kv_len)[None, None, None, :])
    if not parts:
        return None
    return functools.reduce(jnp.logical_and, parts)


def _logits(qi, kj, bias, spec, g: _Geometry, q0, k0, scale):
    """float32 logits (B, heads, bq, bk) of one tile, masked entries at _NEG; and the mask."""
    s = jnp.einsum("bqhd,bkhd->bhqk", qi, kj, preferred_element_type=jnp.float32) * scale
    if bias is not None:
        s = s + _tile(_tile(bias, 2, q0, g.bq, g.tq), 3, k0, g.bk, g.tk).astype(jnp.float32)
    mask = _tile_mask(spec, g, q0, k0)
    if mask is not None:
        s = jnp.where(mask, s, _NEG)
    return s, mask


def _forward(q, k, v, spec, bias, scale, g: _Geometry):
    """Output (B, Tq, heads, d) in q.dtype and log-sum-exp (B, heads, Tq) float32.

    Rows that see no key get output 0 and lse +inf (so the backward gives them p = 0).
    """
    b, _, h, d = q.shape
    masked = not spec.empty or g.tk > g.kv_len

    def q_block(i):
        q0 = i * g.bq
        qi = lax.dynamic_slice_in_dim(q, q0, g.bq, 1)

        def k_step(carry, j):
            m, total, acc, seen = carry
            k0 = j * g.bk
            kj, vj = _block(k0, g.bk, (k, 1), (v, 1))
            s, mask = _logits(qi, kj, bias, spec, g, q0, k0, scale)
            m_new = jnp.maximum(m, s.max(-1))
            alpha = jnp.exp(m - m_new)  # rescales what earlier key blocks accumulated
            p = jnp.exp(s - m_new[..., None])
            total = alpha * total + p.sum(-1)
            pv = jnp.einsum(
                "bhqk,bkhd->bqhd", p.astype(v.dtype), vj, preferred_element_type=jnp.float32
            )
            acc = acc * jnp.swapaxes(alpha, 1, 2)[..., None] + pv
            if mask is not None:
                seen = seen | mask.any(-1)
            return (m_new, total, acc, seen), None

        init = (
            jnp.full((b, h, g.bq), -jnp.inf, jnp.float32),
            jnp.zeros((b, h, g.bq), jnp.float32),
            jnp.zeros((b, g.bq, h, d), jnp.float32),
            jnp.zeros((b, h, g.bq), bool) if masked else None,
        )
        (m, total, acc, seen), _ = lax.scan(k_step, init, jnp.arange(g.nk))
        out = acc / jnp.swapaxes(total, 1, 2)[..., None]
        lse = m + jnp.log(total)
        if masked:
            out = jnp.where(jnp.swapaxes(seen, 1, 2)[..., None], out, 0.0)
            lse = jnp.where(seen, lse, jnp.inf)
        return out.astype(q.dtype), lse

    out, lse = lax.map(q_block, jnp.arange(g.nq))  # (nq, B, bq, h, d), (nq, B, h, bq)
    out = jnp.moveaxis(out, 0, 1).reshape(b, g.tq, h, d)
    lse = jnp.moveaxis(lse, 0, 2).reshape(b, h, g.tq)
    return out, lse


def _add_tile(acc: jax.Array, tile: jax.Array, q0, k0, g: _Geometry) -> jax.Array:
    """acc (bB, bH, bQ, bK) += tile at (q0, k0) on its full axes (broadcast axes: at 0)."""
    starts = [0, 0]
    for axis, start, full in ((2, q0, g.tq), (3, k0, g.tk)):
        starts.append(0 if acc.shape[axis] == 1 and full != 1 else start)
    return lax.dynamic_update_slice(acc, lax.dynamic_slice(acc, starts, tile.shape) + tile, starts)


def _backward(scale, g: _Geometry, res, dout):
    """One pass in the FlashAttention-2 order: key blocks outside, query blocks inside.

    dk, dv of a key block accumulate in the inner carry; dq (and dbias) accumulate in
    full-size float32 carries updated one tile at a time. Each tile's logits are recomputed
    from q, k and the saved log-sum-exp.
    """
    q, k, v, spec, bias, out, lse = res
    b, _, h, d = q.shape
    # delta_i = sum_j p_ij dp_ij = dO_i . O_i (FlashAttention-2).
    delta = jnp.einsum("bqhd,bqhd->bhq", dout, out, preferred_element_type=jnp.float32)

    def kv_block(carry, j):
        k0 = j * g.bk
        kj, vj = _block(k0, g.bk, (k, 1), (v, 1))

        def q_step(inner, i):
            dk, dv, dq, dbias = inner
            q0 = i * g.bq
            qi, doi, lse_i, delta_i = _block(q0, g.bq, (q, 1), (dout, 1), (lse, 2), (delta, 2))
            s, _ = _logits(qi, kj, bias, spec, g, q0, k0, scale)
            p = jnp.exp(s - lse_i[..., None])  # masked entries and unseen rows: exactly 0
            dp = jnp.einsum("bqhd,bkhd->bhqk", doi, vj, preferred_element_type=jnp.float32)
            ds = p * (dp - delta_i[..., None])  # d loss / d logits
            dv = dv + jnp.einsum(
                "bhqk,bqhd->bkhd", p.astype(dout.dtype), doi, preferred_element_type=jnp.float32
            )
            dk = dk + jnp.einsum(
                "bhqk,bqhd->bkhd", ds.astype(q.dtype), qi, preferred_element_type=jnp.float32
            )
            dq_i = jnp.einsum(
                "bhqk,bkhd->bqhd", ds.astype(k.dtype), kj, preferred_element_type=jnp.float32
            )
            dq = lax.dynamic_update_slice_in_dim(
                dq, lax.dynamic_slice_in_dim(dq, q0, g.bq, 1) + dq_i, q0, 1
            )
            if dbias is not None:
                tile_shape = _tile(_tile(bias, 2, q0, g.bq, g.tq), 3, k0, g.bk, g.tk).shape
                dbias = _add_tile(dbias, _sum_to(ds, tile_shape), q0, k0, g)
            return (dk, dv, dq, dbias), None

        zeros = jnp.zeros((b, g.bk, h, d), jnp.float32)
        (dk, dv, dq, dbias), _ = lax.scan(q_step, (zeros, zeros, *carry), jnp.arange(g.nq))
        return (dq, dbias), ((dk * scale).astype(k.dtype), dv.astype(v.dtype))

    init = (
        jnp.zeros((b, g.tq, h, d), jnp.float32),
        None if bias is None else jnp.zeros(bias.shape, jnp.float32),
    )
    (dq, dbias), (dk, dv) = lax.scan(kv_block, init, jnp.arange(g.nk))
    dk = jnp.moveaxis(dk, 0, 1).reshape(k.shape)
    dv = jnp.moveaxis(dv, 0, 1).reshape(v.shape)
    dq = (dq * scale).astype(q.dtype)
    dbias = None if dbias is None else dbias.astype(bias.dtype)
    return dq, dk, dv, None, dbias


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6))
def _flash(q, k, v, spec, bias, scale, g):
    return _forward(q, k, v, spec, bias, scale, g)[0]


def _flash_fwd(q, k, v, spec, bias, scale, g):
    out, lse = _forward(q, k, v, spec, bias, scale, g)
    return out, (q, k, v, spec, bias, out, lse)


_flash.defvjp(_flash_fwd, _backward)


def chunked_attention(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    spec: MaskSpec,
    bias: jax.Array | None = None,
    scale: float | None = None,
    *,
    block_q: int = DEFAULT_BLOCK,
    block_k: int = DEFAULT_BLOCK,
) -> jax.Array:
    """Exact attention in (block_q x block_k) tiles; same contract as the XLA path.

    Args:
      q: (B, Tq, heads, d); k, v: (B, Tk, heads, d).
      spec: the mask in factored form (see :class:`MaskSpec`); ``MaskSpec()`` for none.
      bias: optional float (bB, bH, bQ, bK), each dim 1 or full; differentiable.
      scale: logit scale, default 1/sqrt(d).
      block_q, block_k: target tile sizes; lengths are padded up to whole tiles (padded
        keys are masked out, padded queries dropped).

    Returns:
      (B, Tq, heads, d) in q.dtype.
    """
    tq, tk = q.shape[1], k.shape[1]
    scale = q.shape[-1] ** -0.5 if scale is None else float(scale)
    nq, bq = block_count(tq, block_q)
    nk, bk = block_count(tk, block_k)
    g = _Geometry(tq=nq * bq, tk=nk * bk, bq=bq, bk=bk, kv_len=tk)
    q = _pad_to(q, 1, g.tq, tq, 0)
    k = _pad_to(k, 1, g.tk, tk, 0)
    v = _pad_to(v, 1, g.tk, tk, 0)
    # Padded keys are masked by position (kv_len), so the ids / mask pads may hold anything.
    spec = MaskSpec(
        dense=None
        if spec.dense is None
        else _pad_to(_pad_to(spec.dense, 2, g.tq, tq, False), 3, g.tk, tk, False),
        q_steps=None if spec.q_steps is None else _pad_to(spec.q_steps, 1, g.tq, tq, 0),
        kv_steps=None if spec.kv_steps is None else _pad_to(spec.kv_steps, 1, g.tk, tk, 0),
        q_segments=None if spec.q_segments is None else _pad_to(spec.q_segments, 1, g.tq, tq, 0),
        kv_segments=None if spec.kv_segments is None else _pad_to(spec.kv_segments, 1, g.tk, tk, 0),
    )
    if bias is not None:
        bias = _pad_to(_pad_to(bias, 2, g.tq, tq, 0), 3, g.tk, tk, 0)
    return _flash(q, k, v, spec, bias, scale, g)[:, :tq]
