"""When cuDNN flash attention can run, and how to call it so that it does.

``jax.nn.dot_product_attention(implementation="cudnn")`` raises instead of falling back
when a shape is outside what it accepts, and it raises inside ``jax.grad`` (its custom-VJP
forward rule re-checks with ``is_training=True``), i.e. after a forward-only test passed.
The rules below mirror jax's own checks, which are identical in jax 0.10.2, 0.11.0 and
main (``check_is_flash_attention`` and ``check_layout`` in
jax/_src/cudnn/fused_attention_stablehlo.py; docs/attention.md links them):

* a CUDA GPU (not ROCm) with cuDNN found by jax, compute capability >= 8.0 (cuDNN's SDPA
  needs Ampere or newer); capability 10.3 needs cuDNN >= 9.11;
* q, k, v all float16 or bfloat16;
* head_dim a multiple of 8, at most 256 on Hopper (9.0) or newer, else at most 128;
* a bias has exactly Tq x Tk trailing dims (only batch / head dims may broadcast). A bool
  mask is turned into such a bias, so every masked call counts as "with bias";
* in training (the VJP forward rule) with a bias, Tq and Tk must both be even: the
  ``Unsupported sequence length Q 77, KV 77`` error. Since a call cannot know whether it
  will be differentiated, :func:`cudnn_attention` pads odd lengths to even whenever there
  is a mask or bias: padded keys are masked out, padded queries are dropped.

cuDNN's mask is an additive bias (-2^41 in bf16), so a query with no visible key would get
the mean of the values; :func:`cudnn_attention` zeroes those rows as the XLA path does.
Finally, because shape rules cannot see everything the cuDNN frontend checks when XLA
compiles the call (it finds no execution plan on some CUDA / cuDNN builds), the first use
of each (dtype, head_dim, Tq, Tk, masked) on a GPU compiles and runs a 1-batch, 1-head
forward + backward probe; a probe failure becomes a fallback reason instead of a crash.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class GpuInfo:
    """What the cuDNN rules need to know about the default backend."""

    backend: str  # jax.default_backend()
    rocm: bool = False
    compute_capability: tuple[int, int] | None = None
    cudnn_version: int | None = None  # e.g. 90800 for 9.8.0; None if jax found no cuDNN


@functools.cache
def gpu_info() -> GpuInfo:
    """Facts about the default backend (cached: they do not change within a process)."""
    backend = jax.default_backend()
    if backend != "gpu":
        return GpuInfo(backend)
    device = jax.devices()[0]
    version = getattr(device.client, "platform_version", "") or ""
    if "rocm" in version.lower():
        return GpuInfo(backend, rocm=True)
    cc = None
    if getattr(device, "compute_capability", None):
        major, minor = str(device.compute_capability).split(".")[:2]
        cc = (int(major), int(minor))
    cudnn = None
    try:  # jax's private handle on the CUDA plugin; absent without cuDNN.
        from jax._src.lib import cuda_versions

        if cuda_versions is not None:
            cudnn = int(cuda_versions.cudnn_get_version())
    except Exception:  # noqa: BLE001 - any failure means "cuDNN not usable"
        cudnn = None
    return GpuInfo(backend, compute_capability=cc, cudnn_version=cudnn)


def unavailable_reason(
    dtypes: tuple[jnp.dtype, ...], head_dim: int, info: GpuInfo | None = None
) -> str | None:
    """Why cuDNN flash attention cannot run for these inputs on this device, or None.

    Args:
      dtypes: dtypes of q, k, v.
      head_dim: size of the last axis of q, k and v.
      info: device facts (default: :func:`gpu_info`); tests pass their own.
    """
    info = gpu_info() if info is None else info
    if info.backend != "gpu":
        return f"backend is {info.backend!r}, cuDNN needs a CUDA GPU"
    if info.rocm:
        return "ROCm GPU, cuDNN is CUDA-only"
    if info.cudnn_version is None:
        return "jax found no cuDNN library"
    cc = info.compute_capability
    if cc is None or cc < (8, 0):
        return f"compute capability {cc} < 8.0, cuDNN flash attention needs Ampere or newer"
    if cc == (10, 3) and info.cudnn_version < 91100:
        return f"compute capability 10.3 needs cuDNN >= 9.11, found {info.cudnn_version}"
    if any(jnp.dtype(dt) != jnp.dtype(dtypes[0]) for dt in dtypes):
        return f"q, k, v dtypes differ: {[str(jnp.dtype(dt)) for dt in dtypes]}"
    if jnp.dtype(dtypes[0]) not in (jnp.dtype(jnp.bfloat16), jnp.dtype(jnp.float16)):
        return f"dtype is {jnp.dtype(dtypes[0])}, cuDNN flash attention needs bfloat16 or float16"
    h_max = 256 if cc >= (9, 0) else 128
    if head_dim % 8 or head_dim > h_max:
        return f"head_dim {head_dim} is not a multiple of 8 up to {h_max} on sm{cc[0]}{cc[1]}"
    return None


def padded_lengths(tq: int, tk: int, masked: bool) -> tuple[int, int]:
    """Lengths cuDNN gets: odd ones rounded up to even when there is a mask or bias."""
    if not masked:
        return tq, tk
    return tq + tq % 2, tk + tk % 2


def _pad(x: jax.Array, axis: int, length: int, value) -> jax.Array:
    if x.shape[axis] == length:
        return x
    widths = [(0, 0)] * x.ndim
    widths[axis] = (0, length - x.shape[axis])
    return jnp.pad(x, widths, constant_values=value)


def cudnn_attention(
    q: jax.Array,
    k: jax.Array,
    v: jax.Array,
    mask: jax.Array | None,
    bias: jax.Array | None,
    scale: float | None,
    *,
    kernel=None,
) -> jax.Array:
    """cuDNN flash attention with the padding and zeroing that make it match the XLA path.

    Args:
      q: (B, Tq, heads, d); k, v: (B, Tk, heads, d), float16 / bfloat16.
      mask: optional bool, 4-D, broadcastable to (B, heads, Tq, Tk); True = attend.
      bias: optional float, 4-D, broadcastable to (B, heads, Tq, Tk).
      scale: logit scale, default 1/sqrt(d).
      kernel: the fused call, default ``jax.nn.dot_product_attention(implementation=
        "cudnn")``; CPU tests pass the "xla" one to check the padding and zeroing.

    Returns:
      (B, Tq, heads, d) in q.dtype.
    """
    if kernel is None:
        kernel = functools.partial(jax.nn.dot_product_attention, implementation="cudnn")
    tq, tk = q.shape[1], k.shape[1]
    pq, pk = padded_lengths(tq, tk, mask is not None or bias is not None)
    if pk != tk:
        k, v = _pad(k, 1, pk, 0), _pad(v, 1, pk, 0)
        if mask is None:
            mask = jnp.ones((1, 1, 1, tk), bool)
    if mask is not None:
        # cuDNN takes the mask as a bias with exactly (Tq, Tk) trailing dims; batch and head
        # dims stay broadcast (GAM's masks are head-independent: 1/heads of the memory).
        mask = jnp.broadcast_to(mask, mask.shape[:2] + (tq, tk))
        mask = _pad(_pad(mask, 3, pk, False), 2, pq, False)
    if bias is not None:
        bias = jnp.broadcast_to(bias, bias.shape[:2] + (tq, tk)).astype(q.dtype)
        bias = _pad(_pad(bias, 3, pk, 0), 2, pq, 0)
    q = _pad(q, 1, pq, 0)
    out = kernel(q, k, v, bias=bias, mask=mask, scale=scale)
    if mask is not None:
        # A query with no visible key gets zeros (cuDNN would average the values).
        visible = jnp.swapaxes(jnp.any(mask, axis=-1), 1, 2)[..., None]  # (mB, Tq, mH, 1)
        out = jnp.where(visible, out, jnp.zeros((), out.dtype))
    return out[:, :tq]


def eager_failure(fn, *args) -> str | None:
    """Runs ``jax.jit(fn)(*args)`` to completion now, even inside an outer trace.

    Returns None if it ran, else "ExceptionType: first line of the message".
    """
    try:
        with jax.ensure_compile_time_eval():
            jax.block_until_ready(jax.jit(fn)(*args))
    except Exception as e:  # noqa: BLE001 - any failure of a probe means "do not use"
        first = (str(e).strip().splitlines() or [""])[0][:200]
        return f"{type(e).__name__}: {first}"
    return None


@functools.cache
def probe_failure(dtype: str, head_dim: int, tq: int, tk: int, masked: bool) -> str | None:
    """Compiles and runs a (1, Tq|Tk, 1, head_dim) forward + backward on cuDNN, once.

    Returns None if it ran, else the reason it did not.
    """
    rng = np.random.default_rng(0)
    q = rng.standard_normal((1, tq, 1, head_dim)).astype(jnp.dtype(dtype))
    k = rng.standard_normal((1, tk, 1, head_dim)).astype(jnp.dtype(dtype))
    mask = np.ones((1, 1, tq, tk), bool) if masked else None

    def loss(q, k, v):
        return cudnn_attention(q, k, v, mask, None, None).astype(jnp.float32).sum()

    failure = eager_failure(jax.grad(loss, argnums=(0, 1, 2)), q, k, k)
    if failure is None:
        return None
    return f"a cuDNN probe (Tq {tq}, Tk {tk}, masked={masked}) failed: {failure}"
