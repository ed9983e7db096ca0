"""The shared attention function: numbers against a float64 numpy reference and between paths.

CPU (default suite): the XLA path against numpy; the chunked path against the XLA path at
the models' odd lengths (forward and gradients, fp32, rtol 1e-5), its memory, and that it
never builds a (Tq, Tk) array; the cuDNN path's padding / zeroing (run with the XLA kernel)
and its support rules. GPU (``-m gpu``): cuDNN / auto against XLA at the same lengths,
printing for each whether cuDNN really ran (a cuDNN custom call in the lowered HLO)::

    python -m pytest -q -m gpu -o addopts='' tests/nn/test_attention.py -s
"""

import functools
import logging
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.nn import attention, attention_cudnn, step_causal_mask
from gam_jax.nn.attention import (
    CHUNKED_MIN_SCORES,
    IMPLEMENTATIONS,
    _log_fallback,
    _mask_spec,
    choose_implementation,
)
from gam_jax.nn.attention_chunked import block_count, chunked_attention
from gam_jax.nn.attention_cudnn import GpuInfo, cudnn_attention, unavailable_reason

LANG = 77  # GAM's language prefix (T5 tokens, step -1)


def _reference(q, k, v, mask=None, bias=None):
    q, k, v = (np.asarray(x, np.float64) for x in (q, k, v))
    logits = np.einsum("bqhd,bkhd->bhqk", q, k) / np.sqrt(q.shape[-1])
    if bias is not None:
        logits = logits + np.asarray(bias, np.float64)
    if mask is not None:
        logits = np.where(mask, logits, -np.inf)
    with np.errstate(invalid="ignore"):  # rows with no visible key become NaN here
        logits = logits - logits.max(-1, keepdims=True)
    p = np.exp(logits)
    p = p / p.sum(-1, keepdims=True)
    return np.einsum("bhqk,bkhd->bqhd", p, v)


def _qkv(seed, b=2, t=10, h=3, d=64, tk=None):
    rng = np.random.default_rng(seed)
    shapes = [(b, t, h, d), (b, tk or t, h, d), (b, tk or t, h, d)]
    return [rng.standard_normal(s).astype(np.float32) for s in shapes]


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a, np.float64) - b) / np.linalg.norm(b))


# ----------------------------------------------------------------------------- XLA path
def test_dense_matches_reference():
    q, k, v = _qkv(0)
    assert _rel(attention(q, k, v), _reference(q, k, v)) < 1e-6


def test_bias_matches_reference():
    q, k, v = _qkv(1)
    bias = np.random.default_rng(2).standard_normal((1, 3, 10, 10)).astype(np.float32)
    assert _rel(attention(q, k, v, bias=bias), _reference(q, k, v, bias=bias)) < 1e-6


def test_step_ids_give_block_causal_mask():
    # language (-1) x2, step 0 x3, step 1 x3, step 2 x2
    steps = np.array([-1, -1, 0, 0, 0, 1, 1, 1, 2, 2])
    m = np.asarray(step_causal_mask(steps, steps))[0, 0]
    assert m[0].tolist() == [True, True] + [False] * 8  # language sees only language
    assert m[2].tolist() == [True] * 5 + [False] * 5  # step 0 sees language + step 0
    assert m[4, 2:5].all()  # full attention inside a step
    assert m[9].all()  # last step sees everything
    q, k, v = _qkv(3)
    out = attention(q, k, v, step_ids=jnp.asarray(steps))
    ref = _reference(q, k, v, mask=m[None, None])
    assert _rel(out, ref) < 1e-6


def test_step_causality_of_outputs():
    steps = jnp.array([-1, 0, 0, 1, 1, 2])
    q, k, v = _qkv(4, t=6)
    base = np.asarray(attention(q, k, v, step_ids=steps))
    k2, v2 = k.copy(), v.copy()
    k2[:, 3:] += 1.0
    v2[:, 3:] -= 2.0  # perturb steps >= 1
    out = np.asarray(attention(q, k2, v2, step_ids=steps))
    np.testing.assert_array_equal(out[:, :3], base[:, :3])  # steps <= 0 untouched
    assert np.abs(out[:, 3:] - base[:, 3:]).max() > 1e-3


@pytest.mark.parametrize("impl", ["xla", "chunked"])
def test_segment_ids_and_pair_form(impl):
    seg = jnp.array([0, 0, 0, 1, 1, 1, 1, 2, 2, 2])
    q, k, v = _qkv(5)
    m = np.asarray(seg)[:, None] == np.asarray(seg)[None, :]
    out = attention(q, k, v, segment_ids=seg, implementation=impl)
    assert _rel(out, _reference(q, k, v, mask=m)) < 1e-6
    # (q_ids, kv_ids) pair: 2 new queries at step 3 against a cache of steps 0..3.
    kv_steps = jnp.array([0, 0, 1, 1, 2, 2, 3, 3, 4, 4])
    q_steps = jnp.array([3, 3])
    out = attention(q[:, :2], k, v, step_ids=(q_steps, kv_steps), implementation=impl)
    m2 = np.asarray(kv_steps)[None, :] <= np.asarray(q_steps)[:, None]
    assert _rel(out, _reference(q[:, :2], k, v, mask=m2)) < 1e-6


@pytest.mark.parametrize("impl", ["xla", "chunked"])
def test_fully_masked_query_gives_zeros(impl):
    q, k, v = _qkv(6, t=4)
    mask = np.ones((1, 1, 4, 4), bool)
    mask[..., 1, :] = False
    out = np.asarray(attention(q, k, v, mask=mask, implementation=impl))
    assert np.all(out[:, 1] == 0) and np.all(np.isfinite(out))
    assert _rel(np.delete(out, 1, 1), np.delete(_reference(q, k, v, mask), 1, 1)) < 1e-6


def test_bf16_close_to_fp32():
    q, k, v = _qkv(7)
    out = attention(*(jnp.asarray(x, jnp.bfloat16) for x in (q, k, v)))
    assert out.dtype == jnp.bfloat16
    assert _rel(np.asarray(out, np.float32), _reference(q, k, v)) < 2e-2


def test_bad_inputs_name_the_problem():
    q, k, v = _qkv(9)
    with pytest.raises(ValueError, match="implementation must be one of"):
        attention(q, k, v, implementation="flash")
    with pytest.raises(ValueError, match=r"\(B, T, heads, head_dim\)"):
        attention(q[0], k[0], v[0])
    with pytest.raises(ValueError, match="shapes disagree"):
        attention(q, k[:, :, :2], v[:, :, :2])
    with pytest.raises(ValueError, match=r"step_ids: key ids have shape \(1, 7\)"):
        attention(q, k, v, step_ids=(jnp.zeros(10, int), jnp.zeros(7, int)))
    with pytest.raises(ValueError, match="its Tk dim is 7"):
        attention(q, k, v, mask=np.ones((2, 1, 1, 7), bool))


def test_implementations_are_the_config_choices():
    assert IMPLEMENTATIONS == ("xla", "cudnn", "chunked", "auto")


# ------------------------------------------------------- chunked against XLA, fp32 grads
def _gam_steps(t):
    """GAM's step ids at length t: the language prefix at -1, then steps of equal size."""
    if t == 2064 + LANG:
        return np.concatenate([np.full(LANG, -1), np.repeat(np.arange(4), 516)])
    if t == LANG:
        return np.full(t, -1)
    return np.repeat(np.arange(2), [t // 2, t - t // 2])  # 2 views / steps


def _case(t, seed, tq=None):
    """Inputs at length t with GAM's masks, incl. queries that see no key (sample 1).

    With tq < t the queries are the last tq tokens (the predictor's step tokens against the
    language prefix + steps: 2064 x 2141) and the step ids come as a (q, kv) pair.
    """
    tq = t if tq is None else tq
    q, k, v = _qkv(seed, b=2, t=tq, h=2, d=16, tk=t)
    kv_steps = _gam_steps(t)
    steps = jnp.asarray(kv_steps) if tq == t else (jnp.asarray(kv_steps[t - tq :]), kv_steps)
    keep = np.ones((2, t), bool)
    keep[0, -3:] = False  # padded keys
    first = int(np.sum(kv_steps == kv_steps[0]))
    keep[1, :first] = False  # sample 1: the first step's queries see no valid key
    return q, k, v, steps, jnp.asarray(keep)[:, None, None, :]


@functools.partial(jax.jit, static_argnames=("impl", "block"))
def _value_and_grads(q, k, v, bias, mask, step_ids, w, *, impl, block=None):
    """Output and d(sum(out * w))/d(q, k, v[, bias]) of one implementation (jitted once).

    Masks are arguments, not closure constants: XLA would constant-fold them for seconds.
    """

    def loss(q, k, v, bias):
        if block is None:
            out = attention(q, k, v, bias=bias, mask=mask, step_ids=step_ids, implementation=impl)
        else:
            spec = _mask_spec(mask, step_ids, None, q, k)
            out = chunked_attention(q, k, v, spec, bias, None, block_q=block, block_k=block)
        return jnp.sum(out.astype(jnp.float32) * w), out

    argnums = (0, 1, 2) if bias is None else (0, 1, 2, 3)
    (_, out), grads = jax.value_and_grad(loss, argnums, has_aux=True)(q, k, v, bias)
    return [x.astype(jnp.float32) for x in (out, *grads)]


def _compare(q, k, v, bias=None, mask=None, step_ids=None, block=None):
    """(chunked, xla) outputs and gradients as numpy float32 lists."""
    w = np.random.default_rng(99).standard_normal(q.shape).astype(np.float32)
    args = (q, k, v, bias, mask, step_ids, w)
    got = _value_and_grads(*args, impl="chunked", block=block)
    want = _value_and_grads(*args, impl="xla")
    return [np.asarray(x) for x in got], [np.asarray(x) for x in want]


def _assert_close(got, want, rtol):
    for name, a, b in zip(("out", "dq", "dk", "dv", "dbias"), got, want, strict=False):
        # rtol elementwise, atol relative to the array's scale for entries near zero.
        np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * np.abs(b).max(), err_msg=name)


@pytest.mark.parametrize(
    "tq,t", [(t, t) for t in (LANG, 257, 258, 514, 516, 2064 + LANG)] + [(2064, 2064 + LANG)]
)
def test_chunked_matches_xla_at_model_lengths(tq, t):
    q, k, v, steps, keep = _case(t, seed=t, tq=tq)
    # Sample 1's first-step queries see no valid key (with tq < t they are not queries).
    unseen = int(np.sum(_gam_steps(t) == _gam_steps(t)[0])) if tq == t else 0
    # Blocks of 64 make the short lengths span several padded tiles; 2141 runs at the default
    # (5 x 5 tiles of 432, 19 padded rows).
    got, want = _compare(q, k, v, mask=keep, step_ids=steps, block=64 if t < 2000 else None)
    _assert_close(got, want, rtol=1e-5)
    assert np.all(want[0][1, :unseen] == 0) and np.all(got[0][1, :unseen] == 0)
    assert np.all(got[1][1, :unseen] == 0)  # and they pass no gradient to q


def test_chunked_bias_cross_attention_and_bias_grad():
    # T5-like: per-head bias (1, h, Tq, Tk) and a key mask; Tq != Tk (step tokens x language).
    q, k, v = _qkv(11, b=2, t=130, h=2, d=16, tk=LANG)
    bias = np.random.default_rng(12).standard_normal((1, 2, 130, LANG)).astype(np.float32)
    keep = np.ones((2, 1, 1, LANG), bool)
    keep[1, ..., 40:] = False
    got, want = _compare(q, k, v, bias=bias, mask=keep, block=32)
    assert len(got) == 5
    _assert_close(got, want, rtol=1e-5)
    # A bias broadcast over queries: its gradient is summed over the query blocks.
    got, want = _compare(q, k, v, bias=bias[:, :, :1], block=32)
    assert got[4].shape == (1, 2, 1, LANG)
    _assert_close(got, want, rtol=1e-5)


def test_chunked_bf16_close_to_xla():
    q, k, v, steps, keep = _case(258, seed=13)
    q, k, v = (jnp.asarray(x, jnp.bfloat16) for x in (q, k, v))
    got, want = _compare(q, k, v, mask=keep, step_ids=steps, block=64)
    for a, b in zip(got, want, strict=True):
        assert _rel(a, b) < 2e-2


def test_block_count_spreads_padding():
    assert block_count(77, 512) == (1, 77)  # one block: no padding
    assert block_count(2141, 512) == (5, 432)  # 2160 rows, not 2560
    assert block_count(1024, 512) == (2, 512)


def _all_avals(jaxpr):
    for eqn in jaxpr.eqns:
        for var in eqn.outvars:
            yield var.aval
        for param in eqn.params.values():
            for p in param if isinstance(param, (tuple, list)) else (param,):
                inner = getattr(p, "jaxpr", None)
                if inner is not None:
                    yield from _all_avals(getattr(inner, "jaxpr", inner))


@pytest.mark.parametrize("impl", ["xla", "chunked"])
def test_chunked_never_holds_a_tq_by_tk_array(impl):
    # The mask comes from ids and a key-valid vector: nothing of Tq x Tk elements may exist
    # in the forward or the backward (the XLA path, checked too, does build them).
    t = 2064 + LANG
    sd = jax.ShapeDtypeStruct((1, t, 2, 16), jnp.float32)
    steps = jnp.asarray(_gam_steps(t))

    def loss(q, k, v, keep):
        out = attention(q, k, v, mask=keep[:, None, None, :], step_ids=steps, implementation=impl)
        return out.sum()

    jaxpr = jax.make_jaxpr(jax.grad(loss, argnums=(0, 1, 2)))(
        sd, sd, sd, jax.ShapeDtypeStruct((1, t), bool)
    )
    biggest = max(int(np.prod(a.shape)) for a in _all_avals(jaxpr.jaxpr) if hasattr(a, "shape"))
    if impl == "xla":
        assert biggest >= t * t
    else:
        assert biggest < t * t // 10, biggest


def test_chunked_saves_training_memory():
    # value_and_grad of one call, compiled (not run): temporaries of XLA vs chunked.
    b, h, t, d = 1, 4, 1032, 32
    sd = jax.ShapeDtypeStruct((b, t, h, d), jnp.bfloat16)
    steps = jnp.repeat(jnp.arange(4), t // 4)

    def temp_bytes(impl):
        def loss(q, k, v):
            out = attention(q, k, v, step_ids=steps, implementation=impl)
            return out.astype(jnp.float32).sum()

        compiled = jax.jit(jax.grad(loss, argnums=(0, 1, 2))).lower(sd, sd, sd).compile()
        return compiled.memory_analysis().temp_size_in_bytes

    xla, chunked = temp_bytes("xla"), temp_bytes("chunked")
    # XLA keeps float32 logits and probabilities of 4 x 1032^2 (17 MB each) for the backward.
    assert xla > 2 * 4 * 4 * t * t, xla
    assert chunked < xla / 3, (chunked, xla)


@pytest.mark.slow
def test_chunked_memory_at_gam_size():
    # The measurement of docs/attention.md: value_and_grad of one call at GAM's 2141 tokens
    # (B 4, heads 16, head_dim 64, bf16, step ids + key-valid mask). Compiles only (~30 s).
    b, h, t, d = 4, 16, 2064 + LANG, 64
    sd = jax.ShapeDtypeStruct((b, t, h, d), jnp.bfloat16)
    steps = jnp.asarray(_gam_steps(t), jnp.int32)

    def temp_bytes(impl):
        def loss(q, k, v, keep):
            out = attention(
                q, k, v, mask=keep[:, None, None, :], step_ids=steps, implementation=impl
            )
            return out.astype(jnp.float32).sum()

        fn = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2)))
        compiled = fn.lower(sd, sd, sd, jax.ShapeDtypeStruct((b, t), bool)).compile()
        return compiled.memory_analysis().temp_size_in_bytes

    xla, chunked = temp_bytes("xla"), temp_bytes("chunked")
    print(
        f"\ntemp bytes at B {b}, heads {h}, T {t}: xla {xla / 2**20:.1f} MiB, "
        f"chunked {chunked / 2**20:.1f} MiB"
    )
    assert chunked < xla / 5


# ---------------------------------------------------------------- choosing a path (CPU)
@pytest.mark.parametrize("impl", ["cudnn", "auto"])
def test_without_cudnn_large_calls_go_chunked(impl, caplog):
    if jax.default_backend() == "gpu":
        pytest.skip("fallback is tested where there is no GPU")
    small = jax.ShapeDtypeStruct((1, 516, 4, 64), jnp.bfloat16)
    large = jax.ShapeDtypeStruct((1, 2141, 4, 64), jnp.bfloat16)
    assert 516 * 516 < CHUNKED_MIN_SCORES <= 2141 * 2141
    assert choose_implementation(small, small, impl)[0] == "xla"
    used, reason = choose_implementation(large, large, impl)
    assert used == "chunked" and "backend is 'cpu'" in reason
    assert choose_implementation(large, large, "xla") == ("xla", None)
    assert choose_implementation(small, small, "chunked") == ("chunked", None)


def test_cudnn_falls_back_on_cpu_with_logged_reason(caplog):
    if jax.default_backend() == "gpu":
        pytest.skip("fallback is tested where there is no GPU")
    _log_fallback.cache_clear()
    q, k, v = _qkv(8)
    with caplog.at_level(logging.INFO, logger="gam_jax.nn.attention"):
        out = attention(q, k, v, implementation="cudnn")
        attention(q, k, v, implementation="cudnn")  # logged once, not per call
        attention(q, k, v, implementation="auto")
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    infos = [r for r in caplog.records if r.levelno == logging.INFO]
    assert len(warnings) == 1 and len(infos) == 1  # "auto" falling back is routine: info
    assert "cuDNN path unavailable" in caplog.text and "backend is 'cpu'" in caplog.text
    assert "using the xla path" in caplog.text
    assert _rel(out, _reference(q, k, v)) < 1e-6


_H100 = GpuInfo("gpu", compute_capability=(9, 0), cudnn_version=90800)
_A100 = GpuInfo("gpu", compute_capability=(8, 0), cudnn_version=90800)
_BF16 = (jnp.bfloat16,) * 3


def test_cudnn_support_rules():
    assert unavailable_reason(_BF16, 64, _H100) is None
    assert unavailable_reason((jnp.float16,) * 3, 128, _A100) is None
    assert "bfloat16 or float16" in unavailable_reason((jnp.float32,) * 3, 64, _H100)
    assert "dtypes differ" in unavailable_reason(
        (jnp.bfloat16, jnp.bfloat16, jnp.float16), 64, _H100
    )
    assert unavailable_reason(_BF16, 256, _H100) is None  # Hopper: up to 256
    assert "up to 128" in unavailable_reason(_BF16, 256, _A100)
    assert "multiple of 8" in unavailable_reason(_BF16, 60, _H100)
    assert "Ampere" in unavailable_reason(_BF16, 64, GpuInfo("gpu", False, (7, 5), 90800))
    assert "no cuDNN" in unavailable_reason(_BF16, 64, GpuInfo("gpu", False, (9, 0), None))
    assert "ROCm" in unavailable_reason(_BF16, 64, GpuInfo("gpu", rocm=True))
    assert "9.11" in unavailable_reason(_BF16, 64, GpuInfo("gpu", False, (10, 3), 91000))
    assert "backend is 'tpu'" in unavailable_reason(_BF16, 64, GpuInfo("tpu"))
    # Odd lengths are padded, never refused: Q 77, KV 77 with a mask goes to 78 x 78.
    assert attention_cudnn.padded_lengths(77, 77, masked=True) == (78, 78)
    assert attention_cudnn.padded_lengths(77, 77, masked=False) == (77, 77)
    assert attention_cudnn.padded_lengths(2064, 2141, masked=True) == (2064, 2142)


_XLA_KERNEL = functools.partial(jax.nn.dot_product_attention, implementation="xla")


@pytest.mark.parametrize("tq,tk", [(LANG, LANG), (2064 // 8, LANG)])
def test_cudnn_padding_and_zeroing_with_stand_in_kernel(tq, tk):
    # The cuDNN call's padding (odd -> even, padded keys masked, padded queries dropped) and
    # zeroing of queries with no visible key, run on CPU with jax's XLA kernel in its place.
    q, k, v = _qkv(14, b=2, t=tq, h=2, d=16, tk=tk)
    mask = np.ones((2, 1, 1, tk), bool)
    mask[1] = False  # sample 1 sees no key at all
    bias = np.random.default_rng(15).standard_normal((1, 2, tq, tk)).astype(np.float32)
    w = np.random.default_rng(16).standard_normal(q.shape).astype(np.float32)

    def run(fn):
        def loss(q, k, v, b, m):
            out = fn(q, k, v, b, m)
            return jnp.sum(out * w), out

        grad_fn = jax.jit(jax.value_and_grad(loss, (0, 1, 2, 3), has_aux=True))
        (_, out), g = grad_fn(q, k, v, bias, mask)
        return [np.asarray(x) for x in (out, *g)]

    got = run(lambda q, k, v, b, m: cudnn_attention(q, k, v, m, b, None, kernel=_XLA_KERNEL))
    want = run(lambda q, k, v, b, m: attention(q, k, v, mask=m, bias=b))
    assert np.all(got[0][1] == 0)
    _assert_close(got, want, rtol=1e-5)


def test_probe_runs_eagerly_inside_a_trace():
    # The cuDNN probe runs while the model is being traced; the helper must really execute
    # (a staged-out call would hand block_until_ready a tracer and report a failure).
    seen = []

    @jax.jit
    def outer(x):
        seen.append(attention_cudnn.eager_failure(lambda y: y * 2, np.ones(3, np.float32)))
        seen.append(attention_cudnn.eager_failure(lambda y: y.reshape(7), np.ones(3)))
        return x + 1

    assert float(outer(jnp.float32(1))) == 2.0
    assert seen[0] is None
    assert seen[1].startswith("TypeError") or "reshape" in seen[1]


# ------------------------------------------------------------------------------- GPU
def _gpu_cases():
    """(name, Tq, Tk, masks) at the lengths the models use."""
    cases = []
    for t in (LANG, 257, 258, 514, 516, 2064 + LANG):
        cases.append((f"T{t}-nomask", t, t, "none"))
        cases.append((f"T{t}-gam", t, t, "gam"))
    cases.append((f"steps-2064x{2064 + LANG}", 2064, 2064 + LANG, "gam"))
    cases.append((f"cross-2064x{LANG}", 2064, LANG, "keys"))
    cases.append((f"t5-{LANG}-bias", LANG, LANG, "bias"))
    return cases


@pytest.mark.gpu
@pytest.mark.parametrize("impl", ["cudnn", "auto"])
@pytest.mark.parametrize("name,tq,tk,kind", _gpu_cases(), ids=[c[0] for c in _gpu_cases()])
def test_cudnn_runs_or_falls_back_on_gpu(impl, name, tq, tk, kind):
    if jax.default_backend() != "gpu":
        pytest.skip("needs a CUDA GPU")
    b, h, d = 2, 4, 64
    q, k, v = (jnp.asarray(x, jnp.bfloat16) for x in _qkv(17, b=b, t=tq, h=h, d=d, tk=tk))
    kw = {}
    if kind in ("gam", "keys"):
        keep = np.ones((b, 1, 1, tk), bool)
        keep[0, ..., -3:] = False
        kw["mask"] = jnp.asarray(keep)
    if kind == "gam":
        steps = _gam_steps(tk)
        kw["step_ids"] = jnp.asarray(steps) if tq == tk else (steps[tk - tq :], steps)
    if kind == "bias":
        kw["bias"] = jnp.asarray(np.random.default_rng(18).standard_normal((1, h, tq, tk)))
    w = jnp.asarray(np.random.default_rng(19).standard_normal(q.shape), jnp.bfloat16)

    # Masks and weights travel as jit arguments (as in the models), not as constants XLA
    # would fold for seconds.
    @functools.partial(jax.jit, static_argnums=0)
    def fwd(impl_, q, k, v, kw):
        return attention(q, k, v, implementation=impl_, **kw)

    @functools.partial(jax.jit, static_argnums=0)
    def grads(impl_, q, k, v, kw, w):
        def loss(q, k, v):
            return jnp.sum(attention(q, k, v, implementation=impl_, **kw) * w, dtype=jnp.float32)

        return jax.grad(loss, (0, 1, 2))(q, k, v)

    hlo_f = fwd.lower(impl, q, k, v, kw).as_text()
    hlo_b = grads.lower(impl, q, k, v, kw, w).as_text()
    ran_f = "__cudnn$fmha" in hlo_f
    ran_b = re.search(r"__cudnn\$fmha\w*Backward", hlo_b) is not None
    used, reason = choose_implementation(q, k, impl, masked=kind != "none")
    print(
        f"\n[attention {impl:5s} {name:20s}] jax {jax.__version__} cuDNN "
        f"{attention_cudnn.gpu_info().cudnn_version}: forward on cuDNN={ran_f}, "
        f"backward on cuDNN={ran_b}; path {used}" + (f" ({reason})" if reason else "")
    )
    assert ran_f == ran_b == (used == "cudnn")

    got = [fwd(impl, q, k, v, kw), *grads(impl, q, k, v, kw, w)]
    want = [fwd("xla", q, k, v, kw), *grads("xla", q, k, v, kw, w)]
    for label, a, b_ in zip(("out", "dq", "dk", "dv"), got, want, strict=True):
        a, b_ = np.asarray(a, np.float32), np.asarray(b_, np.float32)
        assert np.all(np.isfinite(a)), label
        assert _rel(a, b_) < 2e-2, (label, _rel(a, b_))
