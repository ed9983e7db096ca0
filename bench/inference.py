"""GAM inference in JAX: ``Policy.act`` end to end and the raw jitted step, per batch and H.

    python bench/inference.py --out /tmp/out/inference_jax.json          # GPU, giant
    python bench/inference.py --shapes-only                              # CPU: giant shapes + FLOPs
    python bench/inference.py --config gam-small --image-size 28 \\
        --points 1:1,2:2 --calls 6 --out /tmp/inf.json                          # CPU smoke test

For each point (attention implementation, batch B, history H) the script builds a
:class:`gam_jax.policy.Policy` over B environments with random weights in the real
shapes (generated on the device in ``--dtype``; 1.4 B parameters for gam-giant),
language as 77 cached random embeddings, two 224 x 224 views, and times, after warm-up
into the sliding-window steady state (t > H):

* ``jax_policy_act``: ``Policy.act`` from host uint8 images and float proprio
  (validation, normalisation, transfers, the step, denormalised numpy out);
* ``jax_step``: the same jitted :func:`gam_jax.policy.step.step` from device-resident
  inputs, each call blocked on (latency);
* ``jax_step_pipelined``: ``calls`` steps dispatched back to back, one block at the end
  (throughput; host dispatch overlapped).

The two call types alternate in ``--rounds`` rounds. Batch 1 gets ``--calls`` calls per
type (>= 500 for the issue's numbers); larger batches get as many as ``--point-seconds``
allows, at least ``--min-calls`` (each record's ``n`` and ``calls_note`` say so).

FLOPs are counted from the model's shapes (``gam_jax.utils.flops``: every matmul and conv of the
step's jaxpr; the policy step's steady-state branch), once per H at B = 1 and scaled by
B: the rollout path without the depth head, and with the depth head on the H V
predicted frames. Achieved TFLOP/s = rollout FLOPs / median time. ``--shapes-only``
checks every point's shapes with ``jax.eval_shape`` and prints the FLOPs without
allocating anything (the giant check on a CPU).

Points run in the order given (``--points``; default batch 1 first); the first
``--attn`` implementation runs every point, later ones the first point only (right
after it, so the attention lever is measured before the batch sweep). A point
that would not fit in the time budget (``--seconds`` or ``$BENCH_DEADLINE``) is recorded
as skipped; an out-of-memory point is recorded with its error, and larger batches at
that H are skipped. The JSON is rewritten after every point.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import envinfo, fill  # noqa: E402
from bench.stages import say  # noqa: E402
from bench.timing import ClockSampler, Deadline, stats_ms  # noqa: E402
from gam_jax.utils.flops import count_flops  # noqa: E402

DEFAULT_POINTS = "1:1,1:4,64:1,8:1,256:1"
INSTRUCTION = "put the red cube on the plate"
LANGUAGE_TOKENS = 12  # valid T5 tokens of the instruction; the rest of the 77 is padding


# --------------------------------------------------------------------------- setup
def parse_points(text: str) -> list[tuple[int, int]]:
    """``"1:1,64:1"`` -> [(batch, history), ...]."""
    out = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        try:
            b, h = (int(v) for v in item.split(":"))
        except ValueError:
            raise SystemExit(f"--points: {item!r} is not BATCH:HISTORY (e.g. 64:1)") from None
        if b <= 0 or h <= 0:
            raise SystemExit(f"--points: {item!r} needs a positive batch and history")
        out.append((b, h))
    return out


def resolve_attn(impl: str, dtype: str) -> str:
    """``auto``: cuDNN flash attention on a GPU in bf16/fp16, else XLA."""
    import jax

    if impl != "auto":
        return impl
    return "cudnn" if jax.default_backend() == "gpu" and dtype != "float32" else "xla"


def model_config(args, attn: str, pred_attn: str, history: int):
    return gam_config(args.config, args.dtype, attn, pred_attn, history, args.image_size, args.scan)


def gam_config(
    name: str,
    dtype: str,
    attn: str,
    pred_attn: str,
    history: int,
    image_size: int | None = None,
    scan: bool = False,
):
    """The preset ``name`` computing and storing its params in ``dtype``, with the given
    attention implementations (backbone, predictor), history and image side (None: the
    preset's); ``scan``: the backbone's identical blocks as one ``lax.scan`` over stacked
    params (fewer arrays for the jit call to hand over: 514 instead of GAM-Giant's 1,006).
    bench/eval_scale.py builds its policy from it too."""
    from gam_jax.models import gam

    cfg = gam.get_config(name)
    over = {"history": history}
    if image_size:
        over["image_size"] = image_size
    return cfg.replace(
        backbone=cfg.backbone.replace(dtype=dtype, param_dtype=dtype, attn_impl=attn, scan=scan),
        predictor=dataclasses.replace(cfg.predictor, dtype=dtype, attn_impl=pred_attn),
        **over,
    )


def random_params(model, dtype: str, seed: int = 0) -> dict:
    """Random params in the model's shapes on the default device (:mod:`bench.fill`):
    backbone, predictor and action head in ``dtype``, the depth head in its own."""
    return fill.random_params(model.param_shapes(), dtype, seed)


def abstract(tree):
    import jax

    return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), tree)


def param_shapes(model, dtype: str) -> dict:
    """``random_params``' dtypes without allocating (for --shapes-only)."""
    import jax
    import jax.numpy as jnp

    leaves, treedef = jax.tree_util.tree_flatten_with_path(model.param_shapes())
    dt = jnp.dtype(dtype)
    out = [
        jax.ShapeDtypeStruct(
            leaf.shape,
            leaf.dtype
            if fill.leaf_kind(path) == "head" or not jnp.issubdtype(leaf.dtype, jnp.floating)
            else dt,
        )
        for path, leaf in leaves
    ]
    return jax.tree_util.tree_unflatten(treedef, out)


def language_encoder(cfg):
    """texts -> (emb (n, L, E) float32, mask (n, L) bool): 77 cached T5-like states."""
    import numpy as np

    c = cfg.predictor

    def encode(texts):
        rng = np.random.default_rng(len(texts))
        emb = rng.standard_normal((len(texts), c.language_len, c.language_dim)).astype(np.float32)
        mask = np.zeros((len(texts), c.language_len), bool)
        mask[:, : min(LANGUAGE_TOKENS, c.language_len)] = True
        return emb, mask

    return encode


def norm_stats(dim: int):
    import numpy as np

    from gam_jax.policy import NormStats

    q01 = -np.linspace(1.0, 2.0, dim)
    return NormStats(q01=q01, q99=-q01, mask=np.arange(dim) < dim - 1)


def observations(cfg, batch: int, sets: int = 3, seed: int = 0) -> list[dict]:
    """``sets`` random observations (uint8 images, raw proprio) to rotate through."""
    import numpy as np

    rng = np.random.default_rng(seed)
    shape = (batch, cfg.views, cfg.image_size, cfg.image_size, 3)
    return [
        {
            "images": rng.integers(0, 256, shape, dtype=np.uint8),
            "proprio": rng.uniform(-0.5, 0.5, (batch, cfg.proprio_dim)).astype(np.float32),
        }
        for _ in range(sets)
    ]


# --------------------------------------------------------------------------- FLOPs
def step_fns(model):
    """The jittable pieces of one policy step: (language, init, step)."""
    from gam_jax.policy.step import init_state, language_state
    from gam_jax.policy.step import step as policy_step

    def language(p, emb, mask):
        return language_state(model, p, emb, mask)

    def init(lang, n, h):
        return init_state(model, lang, n, h)

    def step(p, s, images, proprio, view):
        return policy_step(model, p, s, images, proprio, view)

    return language, init, step


def abstract_inputs(model, pshapes, batch: int, history: int):
    """ShapeDtypeStructs of (language, state, images, proprio, view) for one point."""
    import jax
    import jax.numpy as jnp

    cfg = model.config
    c = cfg.predictor
    language, init, _ = step_fns(model)
    emb = jax.ShapeDtypeStruct((batch, c.language_len, c.language_dim), jnp.float32)
    mask = jax.ShapeDtypeStruct((batch, c.language_len), jnp.bool_)
    lang = jax.eval_shape(language, pshapes, emb, mask)
    state = jax.eval_shape(lambda lg: init(lg, batch, history), lang)
    images = jax.ShapeDtypeStruct((batch, cfg.views, cfg.image_size, cfg.image_size, 3), jnp.uint8)
    proprio = jax.ShapeDtypeStruct((batch, cfg.proprio_dim), jnp.float32)
    view = jax.ShapeDtypeStruct((batch, cfg.views), jnp.bool_)
    return lang, state, images, proprio, view


def count_point_flops(model, pshapes, history: int) -> dict:
    """Matmul/conv FLOPs of one step at B = 1 (linear in B), by part."""
    import jax
    import jax.numpy as jnp

    cfg = model.config
    _, _, step = step_fns(model)
    _, state, images, proprio, view = abstract_inputs(model, pshapes, 1, history)
    total = count_flops(step, pshapes, state, images, proprio, view)
    enc = count_flops(lambda p, im: model.encode(p, im[:, None]), pshapes, images)
    tok = jax.ShapeDtypeStruct(
        (1, history, cfg.views, cfg.tokens_per_view, cfg.backbone.width), jnp.float32
    )
    act_tok = jax.ShapeDtypeStruct((1, history, cfg.views, cfg.backbone.width), jnp.float32)
    sv = jax.ShapeDtypeStruct((1, history), jnp.bool_)
    vv = jax.ShapeDtypeStruct((1, history, cfg.views), jnp.bool_)
    dec = count_flops(
        lambda p, t, a, s, v: model.decode(p, t, a, s, v), pshapes, tok, act_tok, sv, vv
    )
    dec_depth = count_flops(
        lambda p, t, a, s, v: model.decode(p, t, a, s, v, depth=True), pshapes, tok, act_tok, sv, vv
    )
    newest = jax.ShapeDtypeStruct((1, 1, cfg.views, cfg.backbone.width), jnp.float32)
    vnow = jax.ShapeDtypeStruct((1, 1, cfg.views), jnp.bool_)
    head = count_flops(lambda p, t, v: model.actions(p, t, v), pshapes, newest, vnow)
    depth = dec_depth.total - dec.total
    try:  # the trainer's analytic count, as a cross-check (it recomputes the language prefix)
        from gam_jax.train.flops import rollout_flops

        analytic = float(rollout_flops(cfg, history))
    except Exception as e:
        analytic = f"unavailable: {type(e).__name__}: {e}"
    return {
        "analytic_rollout_gam_jax_train_flops": analytic,
        "rollout": total.total,
        "rollout_with_depth_head": total.total + depth,
        "parts": {
            "shallow_encoder": enc.total,
            "predictor": total.total - enc.total - dec.total - head.total,
            "deep_decoder": dec.total,
            "action_head": head.total,
            "depth_head_on_HV_frames": depth,
        },
        "conv": total.conv,
        "while_loops": total.while_loops,
        "note": "matmul+conv FLOPs from the step's jaxpr at B=1 (scale by B); a cond or "
        "switch counts its heaviest branch (the sliding-window steady state)",
    }


# ------------------------------------------------------------------------ measure
def _is_oom(e: Exception) -> bool:
    s = str(e)
    return "RESOURCE_EXHAUSTED" in s or "Out of memory" in s or "out of memory" in s


def _peak_gb() -> float | None:
    import jax

    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:
        return None
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 2**30


def measure_point(args, params, batch: int, history: int, attn: str, pred_attn: str, dl):
    """All records of one point; raises on errors (OOM included)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gam_jax.models.gam import GAM
    from gam_jax.policy import Policy, PolicyConfig
    from gam_jax.policy.validation import validate_observation

    cfg = model_config(args, attn, pred_attn, history)
    model = GAM(cfg)
    policy = Policy(
        cfg,
        params,
        norm_stats(cfg.action_dim),
        norm_stats(cfg.proprio_dim),
        language_encoder=language_encoder(cfg),
        policy_config=PolicyConfig(num_envs=batch, history=history),
    )
    obs = observations(cfg, batch)
    t0 = time.perf_counter()
    policy.reset(INSTRUCTION)
    reset_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    first = policy.act(obs[0])
    first_s = time.perf_counter() - t0
    warm = []
    for i in range(history + 3):  # into the sliding window (t > H), steady shapes
        t0 = time.perf_counter()
        chunk = policy.act(obs[(i + 1) % len(obs)])
        warm.append(time.perf_counter() - t0)
    finite = bool(np.isfinite(first).all() and np.isfinite(chunk).all())
    est = float(np.median(warm[-3:]))
    if batch == 1:
        calls, note = args.calls, f"{args.calls} calls per type after {history + 4} warm-up"
    else:
        fit = int(args.point_seconds / max(3 * est, 1e-6))
        calls = max(args.min_calls, min(args.calls, fit))
        note = (
            f"{calls} calls per type (batch > 1: fewer, budget {args.point_seconds:.0f} s "
            f"at ~{est * 1e3:.0f} ms per call)"
        )
    per_round = max(1, calls // args.rounds)

    # The raw step: the jitted function Policy.act calls (the same compiled executable),
    # fed device-resident inputs; if Policy's internals moved, the same step_lib.step
    # jitted here from the public pieces (one more compile).
    dev = [
        (
            jax.device_put(o["images"]),
            jax.device_put(policy.proprio_stats.normalize(o["proprio"]).astype(np.float32)),
            jax.device_put(np.ones((batch, cfg.views), bool)),
        )
        for o in obs
    ]
    # Policy._step donates its state: the raw loop runs on a copy, Policy.act keeps its own.
    raw, state, source = (
        getattr(policy, "_step", None),
        jax.tree_util.tree_map(jnp.copy, getattr(policy, "_state", None)),
        "Policy._step",
    )
    try:
        a, state = raw(params, state, *dev[0])
    except TypeError:
        language, init, step = step_fns(model)
        raw, source = jax.jit(step), "step_lib.step, own jit"
        emb, mask = language_encoder(cfg)([INSTRUCTION] * batch)
        state = init(language(params, jnp.asarray(emb), jnp.asarray(mask)), batch, history)
    t0 = time.perf_counter()
    for i in range(history + 3):
        a, state = raw(params, state, *dev[i % len(dev)])
    a.block_until_ready()
    raw_warm_s = time.perf_counter() - t0

    act_t, raw_t, pipe_t = [], [], []
    with ClockSampler() as clocks:
        for _ in range(args.rounds):
            for i in range(per_round):
                o = obs[i % len(obs)]
                t0 = time.perf_counter()
                policy.act(o)
                act_t.append(time.perf_counter() - t0)
            for i in range(per_round):
                t0 = time.perf_counter()
                a, state = raw(params, state, *dev[i % len(dev)])
                a.block_until_ready()
                raw_t.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for i in range(per_round):
                a, state = raw(params, state, *dev[i % len(dev)])
            a.block_until_ready()
            pipe_t.append((time.perf_counter() - t0) / per_round)

    # Version 1 in the same call (--cond-baseline, batch 1): the same step with the phase
    # chosen on the device (``lax.cond`` on t, phase=None), timed like the raw step, so
    # the lever's gain is measured on one card whatever card the call lands on.
    cond_t, cond_warm_s = [], None
    if args.cond_baseline and batch == 1:
        import functools

        from gam_jax.policy.step import step as policy_step

        cond_step = jax.jit(
            functools.partial(
                policy_step, policy.model, decode_horizon=policy.decode_horizon, phase=None
            )
        )
        t0 = time.perf_counter()
        cstate = state
        for i in range(3):
            a, cstate = cond_step(params, cstate, *dev[i % len(dev)])
        a.block_until_ready()
        cond_warm_s = time.perf_counter() - t0
        for i in range(per_round * args.rounds):
            t0 = time.perf_counter()
            a, cstate = cond_step(params, cstate, *dev[i % len(dev)])
            a.block_until_ready()
            cond_t.append(time.perf_counter() - t0)

    # Where Policy.act's host time goes: validation and the three transfers alone.
    val_t, put_t = [], []
    for i in range(20):
        o = obs[i % len(obs)]
        t0 = time.perf_counter()
        v = validate_observation(
            o, num_envs=batch, views=cfg.views, image_size=cfg.image_size,
            proprio_dim=cfg.proprio_dim,
        )  # fmt: skip
        val_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jax.block_until_ready([jax.device_put(v[k]) for k in ("images", "proprio", "view_mask")])
        put_t.append(time.perf_counter() - t0)

    common = {
        "device": args.device_name,
        "model": args.config,
        "batch": batch,
        "history": history,
        "attn": attn,
        "predictor_attn": pred_attn,
        "scan": bool(args.scan),
        "param_arrays": len(jax.tree_util.tree_leaves(params)),
        "dtype": args.dtype,
        "image_size": cfg.image_size,
        "views": cfg.views,
        "language_tokens": cfg.predictor.language_len,
        "calls_note": note,
        "finite": finite,
        "clocks": clocks.summary(),
        "peak_memory_gib": _peak_gb(),
    }
    pipe = stats_ms(pipe_t)
    return [
        {
            "name": "jax_policy_act",
            **common,
            **stats_ms(act_t),
            "reset_s": reset_s,
            "first_call_s": first_s,
            "host_validate_ms": float(np.median(val_t) * 1e3),
            "host_to_device_ms": float(np.median(put_t) * 1e3),
        },
        {
            "name": "jax_step",
            **common,
            **stats_ms(raw_t),
            "warmup_s": raw_warm_s,
            "raw_step_source": source,
        },  # fmt: skip
        {
            "name": "jax_step_pipelined",
            **common,
            "n": per_round * args.rounds,
            "median_ms": pipe["median_ms"],
            "rounds_ms": [t * 1e3 for t in pipe_t],
        },
    ] + (
        [{"name": "jax_step_cond", **common, **stats_ms(cond_t), "warmup_s": cond_warm_s,
          "note": "version 1: phase chosen on the device (lax.cond), blocking calls"}]
        if cond_t else []
    )  # fmt: skip


def add_rates(rec: dict, flops: dict) -> None:
    """chunks/s and achieved TFLOP/s from the median time and the B=1 FLOP count."""
    if "median_ms" not in rec:
        return
    s = rec["median_ms"] / 1e3
    b = rec["batch"]
    rec["chunks_per_s"] = b / s
    rec["flops_rollout"] = flops["rollout"] * b
    rec["flops_rollout_with_depth_head"] = flops["rollout_with_depth_head"] * b
    rec["tflops"] = rec["flops_rollout"] / s / 1e12


def profile(args, params, dl) -> None:
    """A jax.profiler trace of a few batch-1 steps (first point's H) into --profile-dir."""
    import jax

    from gam_jax.models.gam import GAM

    b, h = args.point_list[0]
    cfg = model_config(args, args.attn_list[0], args.pred_attn_for(args.attn_list[0]), h)
    model = GAM(cfg)
    language, init, step = step_fns(model)
    emb, mask = language_encoder(cfg)([INSTRUCTION] * b)
    state = init(language(params, emb, mask), b, h)
    o = observations(cfg, b, sets=1)[0]
    raw = jax.jit(step)
    inputs = (o["images"], o["proprio"], jax.numpy.ones((b, cfg.views), bool))
    for _ in range(h + 3):
        a, state = raw(params, state, *inputs)
    a.block_until_ready()
    jax.profiler.start_trace(args.profile_dir)
    for _ in range(5):
        a, state = raw(params, state, *inputs)
    a.block_until_ready()
    jax.profiler.stop_trace()
    say(f"profile: 5 steps of B={b} H={h} in {args.profile_dir}", flush=True)


# ---------------------------------------------------------------------------- main
def shapes_only(args, record) -> None:
    import jax

    from gam_jax.models.gam import GAM, param_counts

    for h in sorted({h for _, h in args.point_list}):
        cfg = model_config(args, "xla", "xla", h)
        model = GAM(cfg)
        ps = param_shapes(model, args.dtype)
        counts = param_counts(cfg)
        flops = count_point_flops(model, ps, h)
        record["flops"][str(h)] = flops
        say(f"{args.config} H={h}: params {counts['total']:,} ({args.dtype}); FLOPs per chunk "
              f"{flops['rollout'] / 1e12:.3f} T (with depth head "
              f"{flops['rollout_with_depth_head'] / 1e12:.3f} T); parts "
              + ", ".join(f"{k} {v / 1e9:.1f} G" for k, v in flops["parts"].items()),
              flush=True)  # fmt: skip
        step = step_fns(model)[2]
        for b, hh in args.point_list:
            if hh != h:
                continue
            _, state, images, proprio, view = abstract_inputs(model, ps, b, h)
            actions, new_state = jax.eval_shape(step, ps, state, images, proprio, view)
            want = (b, cfg.chunk, cfg.action_dim)
            if tuple(actions.shape) != want:
                raise SystemExit(f"B={b} H={h}: actions {actions.shape}, expected {want}")
            same = jax.tree_util.tree_structure(new_state) == jax.tree_util.tree_structure(state)
            rec = {
                "name": "shapes_only", "model": args.config, "batch": b, "history": h,
                "actions_shape": list(actions.shape), "state_structure_kept": bool(same),
                "state_gib": sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(state))
                / 2**30,
            }  # fmt: skip
            record["records"].append(rec)
            say(f"  B={b:4d} H={h}: actions {tuple(actions.shape)}, state "
                  f"{rec['state_gib']:.2f} GiB, state pytree kept: {same}", flush=True)  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", default="gam-giant", choices=("gam-giant", "gam-small"))
    p.add_argument("--attn", default="cudnn,xla", help="comma list of xla|cudnn|auto")
    p.add_argument("--predictor-attn", default="same", help="same (as --attn)|xla|cudnn|auto")
    p.add_argument("--dtype", default="bfloat16", choices=("bfloat16", "float32"))
    p.add_argument("--points", default=DEFAULT_POINTS, help="BATCH:HISTORY list, in run order")
    p.add_argument("--batches", default=None, help="with --histories: a grid instead of --points")
    p.add_argument("--histories", default="1,4")
    p.add_argument("--calls", type=int, default=500, help="calls per type at batch 1")
    p.add_argument("--min-calls", type=int, default=10, help="at least this many for batch > 1")
    p.add_argument("--point-seconds", type=float, default=25.0, help="timing budget, batch > 1")
    p.add_argument("--rounds", type=int, default=2, help="act/step alternations")
    p.add_argument("--image-size", type=int, default=None, help="override (CPU tests)")
    p.add_argument("--seconds", type=float, default=1e9, help="budget; $BENCH_DEADLINE wins")
    p.add_argument("--compile-estimate", type=float, default=None, help="s, first point")
    p.add_argument("--cache-dir", default="/tmp/gam_jax_compile_cache", help="'' = off")
    p.add_argument("--profile-dir", default=None, help="write a jax.profiler trace here")
    p.add_argument("--tag", default="", help="label stored in every record (e.g. repeat)")
    p.add_argument("--scan", action="store_true", help="the backbone scanned (fewer arrays)")
    p.add_argument("--cond-baseline", action="store_true",
                   help="batch 1: also time the step with the phase chosen on the device")  # fmt: skip
    p.add_argument("--flops-from", default=None, help="reuse the FLOP counts of this JSON")
    p.add_argument("--shapes-only", action="store_true", help="eval_shape + FLOPs, no arrays")
    p.add_argument("--out", default=None, help="JSON path")
    args = p.parse_args(argv)
    if args.batches:
        args.points = ",".join(
            f"{b}:{h}" for h in args.histories.split(",") for b in args.batches.split(",")
        )
    args.point_list = parse_points(args.points)
    dl = Deadline.from_env(args.seconds)

    import jax

    if args.cache_dir and not args.shapes_only:
        jax.config.update("jax_compilation_cache_dir", args.cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    attn = [resolve_attn(a.strip(), args.dtype) for a in args.attn.split(",") if a.strip()]
    args.attn_list = list(dict.fromkeys(attn))  # "auto" may resolve to one already listed
    args.pred_attn_for = lambda a: (
        a if args.predictor_attn == "same" else resolve_attn(args.predictor_attn, args.dtype)
    )
    args.device_name = envinfo.device_name()
    record = {
        "name": "bench_inference",
        **envinfo.environment(("jax",)),
        "args": {k: v for k, v in vars(args).items() if k not in ("pred_attn_for",)},
        "flops": {},
        "records": [],
    }
    if args.flops_from and Path(args.flops_from).is_file():
        src = json.loads(Path(args.flops_from).read_text())
        a = src.get("args", {})
        # Only counts of the same model at the same image size and dtype carry over.
        if (a.get("config"), a.get("image_size"), a.get("dtype")) == (
            args.config,
            args.image_size,
            args.dtype,
        ):
            record["flops"] = src.get("flops", {})
            record["flops_from"] = args.flops_from

    def save():
        envinfo.write_record(args.out, record)

    if args.shapes_only:
        shapes_only(args, record)
        save()
        return 0

    from gam_jax.models.gam import GAM

    t0 = time.perf_counter()
    params = random_params(GAM(model_config(args, "xla", "xla", 1)), args.dtype)
    jax.block_until_ready(params)
    record["params_init_s"] = time.perf_counter() - t0
    n_params = sum(x.size for x in jax.tree_util.tree_leaves(params))
    say(f"params: {n_params:,} on {jax.devices()[0]} in {record['params_init_s']:.1f} s",
          flush=True)  # fmt: skip
    pshapes = abstract(params)
    compile_est = args.compile_estimate or (90.0 if args.config == "gam-giant" else 15.0)
    oom_at: dict[tuple[str, int], int] = {}
    # The first point with every attention implementation (the lever), then the rest.
    plan = [(a, *args.point_list[0]) for a in args.attn_list]
    plan += [(args.attn_list[0], b, h) for b, h in args.point_list[1:]]
    for attn, b, h in plan:
        pred_attn = args.pred_attn_for(attn)
        if str(h) not in record["flops"]:
            t0 = time.perf_counter()
            model = GAM(model_config(args, "xla", "xla", h))
            record["flops"][str(h)] = count_point_flops(model, pshapes, h)
            record["flops"][str(h)]["count_s"] = time.perf_counter() - t0
        base = {"device": args.device_name, "model": args.config, "batch": b, "history": h,
                "attn": attn, "predictor_attn": pred_attn, "dtype": args.dtype, "tag": args.tag}  # fmt: skip
        if (attn, h) in oom_at and b > oom_at[(attn, h)]:
            record["records"].append({"name": "skipped", **base, "why": "larger batch OOMed"})
            continue
        need = compile_est + 10 + (2 * args.calls * 0.03 if b == 1 else args.point_seconds)
        if not dl.allows(need):
            record["records"].append(
                {"name": "skipped", **base, "why": f"time budget ({dl.left():.0f} s left, ~{need:.0f} s needed)"}
            )  # fmt: skip
            say(f"skip B={b} H={h} {attn}: {dl.left():.0f} s left", flush=True)
            save()
            continue
        say(f"B={b} H={h} {attn}: compiling and timing ({dl.left():.0f} s left)")
        # On disk while the point runs: a call killed mid-point (compile of B 256 past the
        # deadline, seen on the H100) still says which point it was in and for how long.
        record["records"].append(
            {"name": "in_progress", **base, "started_utc": time.strftime("%H:%M:%S", time.gmtime()),
             "left_s": round(dl.left(), 1)}
        )  # fmt: skip
        save()
        record["records"].pop()
        t0 = time.perf_counter()
        try:
            recs = measure_point(args, params, b, h, attn, pred_attn, dl)
        except Exception as e:  # OOM or a failure of one point: record it, go on
            if not _is_oom(e):
                import traceback

                traceback.print_exc()
            else:
                oom_at[(attn, h)] = b
            record["records"].append(
                {"name": "error", **base, "error": f"{type(e).__name__}: {str(e)[:1500]}"}
            )
            say(f"B={b} H={h} {attn}: {type(e).__name__}: {str(e)[:300]}", flush=True)
            gc.collect()
            save()
            continue
        wall = time.perf_counter() - t0
        compile_est = max(compile_est * 0.5, recs[0]["first_call_s"] * 1.2)
        for r in recs:
            r["tag"] = args.tag
            r["point_wall_s"] = wall
            add_rates(r, record["flops"][str(h)])
            record["records"].append(r)
        a, s, pp = recs[:3]
        say(
            f"B={b:4d} H={h} attn={attn:5s} act {a['median_ms']:8.2f} ms (p90 {a['p90_ms']:.2f}) "
            f"step {s['median_ms']:8.2f} ms (p90 {s['p90_ms']:.2f}) pipelined {pp['median_ms']:8.2f}"
            f" ms  {s['tflops']:6.1f} TFLOP/s  {s['chunks_per_s']:8.1f} chunks/s  first call "
            f"{a['first_call_s']:.1f} s  finite={a['finite']}",
            flush=True,
        )
        for c in recs[3:]:
            say(f"B={b:4d} H={h} attn={attn:5s} step with lax.cond (version 1) "
                f"{c['median_ms']:8.2f} ms (p90 {c['p90_ms']:.2f})", flush=True)  # fmt: skip
        gc.collect()
        save()
    if args.profile_dir and dl.allows(30):
        try:
            profile(args, params, dl)
        except Exception as e:
            record["profile_error"] = f"{type(e).__name__}: {e}"
    save()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
