"""The one attention function of gam_jax.

Every attention layer in the package (DA3 blocks, the causal future predictor, T5)
calls :func:`attention`, so a faster kernel lands everywhere at once. Masks are
given either as a boolean array or as per-token ids from which the mask is derived
inside the jitted function (never from Python loops over tokens):

* ``step_ids``: block-causal attention. A query at step ``s`` sees keys whose step is
  ``<= s``. With language tokens at step ``-1`` this is exactly GAM's mask: language
  sees only language, step ``t`` sees language and all tokens of steps ``<= t``.
* ``segment_ids``: block-diagonal attention, a query sees keys of its own segment.

Implementations (docs/attention.md has the details and measurements):

* ``"xla"``: dense einsum + float32 softmax. Holds the (B, heads, Tq, Tk) float32 logits
  and probabilities, and saves them for the backward pass.
* ``"chunked"``: exact flash-style attention in pure JAX (gam_jax.nn.attention_chunked):
  no (Tq, Tk) array in the forward or the backward, masks built per tile from the ids.
  For CPU and TPU, and for long sequences where cuDNN cannot run.
* ``"cudnn"``: cuDNN's fused flash attention (gam_jax.nn.attention_cudnn), with odd
  lengths padded where cuDNN needs it. Where cuDNN cannot run at all (no CUDA GPU,
  float32, an unsupported head size, a failed probe) it logs the reason once (warning)
  and takes the same path as ``"auto"`` would without cuDNN.
* ``"auto"``: cuDNN where it can run; otherwise ``"chunked"`` when Tq * Tk is at least
  :data:`CHUNKED_MIN_SCORES`, else ``"xla"`` (reason logged once at info level).

The choice is made from static shapes and dtypes while tracing, never by catching a
failure of the traced call. Every path gives zeros for a query that sees no key.
"""

from __future__ import annotations

import functools
import logging
from typing import Literal

import jax
import jax.numpy as jnp

from gam_jax.nn import attention_cudnn
from gam_jax.nn.attention_chunked import MaskSpec, chunked_attention

Implementation = Literal["xla", "cudnn", "chunked", "auto"]
IMPLEMENTATIONS: tuple[str, ...] = ("xla", "cudnn", "chunked", "auto")
# Without cuDNN, "auto" (and "cudnn") use the chunked path from this many scores per head
# (1024 x 1024): DA3's 2-view global attention (516^2) stays dense, GAM's 2141^2 does not.
CHUNKED_MIN_SCORES = 1024 * 1024

_log = logging.getLogger(__name__)


def step_causal_mask(q_step_ids: jax.Array, kv_step_ids: jax.Array) -> jax.Array:
    """Block-causal mask from per-token step ids.

    Args:
      q_step_ids: int array (B, Tq) or (Tq,).
      kv_step_ids: int array (B, Tk) or (Tk,).

    Returns:
      bool (B, 1, Tq, Tk) (or (1, 1, Tq, Tk) for 1-D ids); True where the query
      may attend, i.e. ``kv_step <= q_step``.
    """
    q = jnp.atleast_2d(q_step_ids)
    k = jnp.atleast_2d(kv_step_ids)
    return k[:, None, None, :] <= q[:, None, :, None]


def segment_mask(q_segment_ids: jax.Array, kv_segment_ids: jax.Array) -> jax.Array:
    """Block-diagonal mask from per-token segment ids.

    Args:
      q_segment_ids: int array (B, Tq) or (Tq,).
      kv_segment_ids: int array (B, Tk) or (Tk,).

    Returns:
      bool (B, 1, Tq, Tk); True where query and key share a segment.
    """
    q = jnp.atleast_2d(q_segment_ids)
    k = jnp.atleast_2d(kv_segment_ids)
    return k[:, None, None, :] == q[:, None, :, None]


def cudnn_unavailable_reason(q: jax.Array, k: jax.Array, v: jax.Array | None = None) -> str | None:
    """Why the cuDNN flash-attention path cannot run for these inputs, or None.

    Static facts only (device, dtypes, head size); odd lengths are padded, not refused.

    Args:
      q: (B, Tq, heads, head_dim) query.
      k: (B, Tk, heads, head_dim) key.
      v: optional (B, Tk, heads, head_dim) value (default: same dtype as k).
    """
    dtypes = (q.dtype, k.dtype, k.dtype if v is None else v.dtype)
    return attention_cudnn.unavailable_reason(dtypes, q.shape[-1])


def choose_implementation(
    q: jax.Array, k: jax.Array, implementation: str = "auto", *, masked: bool = True
) -> tuple[str, str | None]:
    """The path :func:`attention` takes: ("xla" | "cudnn" | "chunked", fallback reason).

    Args:
      q: (B, Tq, heads, d) query (an array or a jax.ShapeDtypeStruct).
      k: (B, Tk, heads, d) key (ditto; v is assumed to share its dtype).
      implementation: one of :data:`IMPLEMENTATIONS`.
      masked: whether the call has a mask or bias (decides cuDNN's padding and probe).

    The reason is None unless a requested cuDNN path was replaced.
    """
    if implementation in ("xla", "chunked"):
        return implementation, None
    tq, tk = q.shape[1], k.shape[1]
    reason = cudnn_unavailable_reason(q, k)
    if reason is None:
        reason = attention_cudnn.probe_failure(jnp.dtype(q.dtype).name, q.shape[-1], tq, tk, masked)
    if reason is None:
        return "cudnn", None
    return ("chunked" if tq * tk >= CHUNKED_MIN_SCORES else "xla"), reason


@functools.cache
def _log_fallback(requested: str, reason: str, used: str) -> None:
    # Cached so a fallback inside a 40-block model logs once, not 40 times per trace.
    # "auto" falling back is routine (CPU, TPU): info. An explicit "cudnn" request: warning.
    level = logging.WARNING if requested == "cudnn" else logging.INFO
    _log.log(level, "attention: cuDNN path unavailable (%s); using the %s path.", reason, used)


def _pair(ids, name: str, b: int, tq: int, tk: int):
    """ids (T,) | (B, T) | a (q, kv) pair -> (q ids (1|B, Tq), kv ids (1|B, Tk))."""
    qs, ks = ids if isinstance(ids, tuple) else (ids, ids)
    qs, ks = jnp.atleast_2d(jnp.asarray(qs)), jnp.atleast_2d(jnp.asarray(ks))
    for x, t, side in ((qs, tq, "query"), (ks, tk, "key")):
        if x.ndim != 2 or x.shape[0] not in (1, b) or x.shape[1] != t:
            raise ValueError(
                f"attention {name}: {side} ids have shape {tuple(x.shape)}, expected "
                f"({t},) or ({b}, {t}) for {side} length {t}; pass a (q_ids, kv_ids) pair "
                "when queries and keys differ"
            )
    return qs, ks


def _mask_spec(mask, step_ids, segment_ids, q: jax.Array, k: jax.Array) -> MaskSpec:
    b, tq, h, _ = q.shape
    tk = k.shape[1]
    dense = None
    if mask is not None:
        dense = jnp.asarray(mask).astype(bool)
        if dense.ndim > 4:
            raise ValueError(f"attention mask must have at most 4 dims, got {dense.shape}")
        dense = dense.reshape((1,) * (4 - dense.ndim) + dense.shape)
        for n, full, name in zip(
            dense.shape, (b, h, tq, tk), ("B", "heads", "Tq", "Tk"), strict=True
        ):
            if n not in (1, full):
                raise ValueError(
                    f"attention mask shape {tuple(dense.shape)} does not broadcast to "
                    f"(B, heads, Tq, Tk) = {(b, h, tq, tk)}: its {name} dim is {n}"
                )
    q_steps = kv_steps = q_seg = kv_seg = None
    if step_ids is not None:
        q_steps, kv_steps = _pair(step_ids, "step_ids", b, tq, tk)
    if segment_ids is not None:
        q_seg, kv_seg = _pair(segment_ids, "segment_ids", b, tq, tk)
    return MaskSpec(dense, q_steps, kv_steps, q_seg, kv_seg)


def _dense(spec: MaskSpec) -> jax.Array | None:
    """The AND of the spec's parts as one bool array broadcastable to (B, h, Tq, Tk)."""
    parts = [] if spec.dense is None else [spec.dense]
    if spec.q_steps is not None:
        parts.append(step_causal_mask(spec.q_steps, spec.kv_steps))
    if spec.q_segments is not None:
        parts.append(segment_mask(spec.q_segments, spec.kv_segments))
    return functools.reduce(jnp.logical_and, parts) if parts else None


def attention(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    *,
    mask: jax.Array | None = None,
    step_ids: jax.Array | tuple[jax.Array, jax.Array] | None = None,
    segment_ids: jax.Array | tuple[jax.Array, jax.Array] | None = None,
    scale: float | None = None,
    bias: jax.Array | None = None,
    implementation: Implementation = "xla",
) -> jax.Array:
    """Scaled dot-product attention, multi-head, softmax in float32.

    Args:
      q: (B, Tq, heads, head_dim) queries.
      k: (B, Tk, heads, head_dim) keys.
      v: (B, Tk, heads, head_dim) values.
      mask: optional bool, broadcastable to (B, heads, Tq, Tk); True = attend.
      step_ids: optional int (B, T) / (T,) step ids shared by queries and keys, or a
        pair (q_step_ids (B, Tq), kv_step_ids (B, Tk)) when they differ (KV cache).
        Keys at a later step than the query are masked out.
      segment_ids: optional int ids (or a (q, kv) pair); attention stays within a segment.
      scale: logit scale; default 1/sqrt(head_dim).
      bias: optional additive float bias broadcastable to (B, heads, Tq, Tk)
        (T5's relative position bias).
      implementation: ``"xla"``, ``"chunked"``, ``"cudnn"`` or ``"auto"`` (module
        docstring; a replaced cuDNN path is logged once with its reason).

    Returns:
      (B, Tq, heads, head_dim) in the dtype of ``q``. A query that sees no key gives 0.
    """
    if implementation not in IMPLEMENTATIONS:
        raise ValueError(
            f"attention implementation must be one of {IMPLEMENTATIONS}, got {implementation!r}"
        )
    if q.ndim != 4 or k.ndim != 4 or v.ndim != 4:
        raise ValueError(
            "attention expects (B, T, heads, head_dim) inputs, got shapes "
            f"q{tuple(q.shape)} k{tuple(k.shape)} v{tuple(v.shape)}"
        )
    if k.shape != v.shape or q.shape[0] != k.shape[0] or q.shape[2:] != k.shape[2:]:
        raise ValueError(
            f"attention shapes disagree: q{tuple(q.shape)} k{tuple(k.shape)} v{tuple(v.shape)}"
        )
    spec = _mask_spec(mask, step_ids, segment_ids, q, k)
    if bias is not None:
        bias = jnp.asarray(bias)
        bias = bias.reshape((1,) * (4 - bias.ndim) + bias.shape)

    impl, reason = choose_implementation(
        q, k, implementation, masked=not spec.empty or bias is not None
    )
    if reason is not None:
        _log_fallback(implementation, reason, impl)
    if impl == "cudnn":
        return attention_cudnn.cudnn_attention(q, k, v, _dense(spec), bias, scale)
    if impl == "chunked":
        return chunked_attention(q, k, v, spec, bias, scale)
    return _xla_attention(q, k, v, _dense(spec), bias, scale)


def _xla_attention(q, k, v, mask, bias, scale):
    head_dim = q.shape[-1]
    scale = head_dim**-0.5 if scale is None else scale
    # Logits and softmax in float32 whatever the compute dtype: bf16 softmax over
    # ~1000 keys loses the small probabilities the reference keeps.
    logits = jnp.einsum("bqhd,bkhd->bhqk", q, k, preferred_element_type=jnp.float32)
    logits = logits * scale
    if bias is not None:
        logits = logits + bias.astype(jnp.float32)
    if mask is not None:
        logits = jnp.where(mask, logits, jnp.finfo(jnp.float32).min)
    probs = jax.nn.softmax(logits, axis=-1)
    if mask is not None:
        # A query with no visible key gets zeros instead of a uniform average.
        probs = jnp.where(jnp.any(mask, axis=-1, keepdims=True), probs, 0.0)
    out = jnp.einsum(
        "bhqk,bkhd->bqhd", probs.astype(v.dtype), v, preferred_element_type=jnp.float32
    )
    return out.astype(q.dtype)
