"""One pretraining step of GAM through the trainer's own step and sharding code.

    # memory analysis from shapes only, 8 fake CPU devices, FSDP 8:
    XLA_FLAGS="--xla_force_host_platform_device_count=8 \\
      --xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED" \\
    python bench/train_step.py --analyze --mesh-fsdp 8 --batch-per-device 1 16 \\
        --remat full --attn chunked
    # timing on a GPU (random weights in the real shapes):
    python bench/train_step.py --batch-per-device 4 8 16 --remat full --attn auto

Prints one JSON record per configuration (and writes them to ``--out``): compile
seconds, per-device bytes (arguments, outputs, temporaries from XLA's memory analysis),
and with timing: step time, samples/s, model FLOPs per sample (``gam_jax.train.flops``),
MFU against the card's dense bf16 peak, peak memory.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import platform
import sys
import time


def build_config(args, batch: int):
    from gam_jax.train import config as C

    cfg = C.get_config(args.preset)
    m = cfg.model
    remat = args.remat
    bb = dataclasses.replace(m.backbone, dtype=args.dtype, attn_impl=args.attn, remat=remat,
                             **({} if args.scan is None else {"scan": args.scan}))
    pred = dataclasses.replace(m.predictor, dtype=args.dtype, attn_impl=args.attn,
                               remat=args.predictor_remat or remat)
    loss = dataclasses.replace(m.loss, lambda_depth=0.0 if args.no_depth else m.loss.lambda_depth)
    model = m.replace(backbone=bb, predictor=pred, loss=loss, history=args.history)
    mesh = C.MeshConfig(data=args.mesh_data, fsdp=args.mesh_fsdp)
    return cfg.replace(model=model, source="synthetic", batch_size=batch, mesh=mesh,
                       steps=max(args.steps, 1))


def abstract_batch(cfg, sharding):
    import jax

    from gam_jax.models.gam.synthetic import random_batch
    from gam_jax.train.step import model_batch

    host = model_batch(random_batch(cfg.model, 1), cfg.model)

    def spec(x):
        return jax.ShapeDtypeStruct((cfg.batch_size, *x.shape[1:]), x.dtype, sharding=sharding)

    return {k: spec(v) for k, v in host.items()}


def random_state(target, seed: int = 0):
    """A state with random values in the target shapes, made on the devices."""
    import jax
    import jax.numpy as jnp

    shardings = jax.tree_util.tree_map(lambda x: x.sharding, target)

    def make(key):
        leaves, tree = jax.tree_util.tree_flatten(target)
        keys = jax.random.split(key, len(leaves))
        out = []
        for k, x in zip(keys, leaves, strict=True):
            if jnp.issubdtype(x.dtype, jnp.floating):
                out.append((0.02 * jax.random.normal(k, x.shape, jnp.float32)).astype(x.dtype))
            else:
                out.append(jnp.zeros(x.shape, x.dtype))
        return jax.tree_util.tree_unflatten(tree, out)

    return jax.jit(make, out_shardings=shardings)(jax.random.key(seed))


def run_one(args, batch_per_device: int) -> dict:
    import jax
    import numpy as np

    from gam_jax.models.gam import GAM
    from gam_jax.train import flops, optim, trainer
    from gam_jax.train import sharding as sh
    from gam_jax.train import state as state_lib
    from gam_jax.train.step import jit_step, make_step

    n = jax.device_count()
    cfg = build_config(args, batch_per_device * n)
    mesh = sh.make_mesh(cfg.mesh)
    shapes = GAM(cfg.model).param_shapes()
    opt = optim.make(cfg.optim, state_lib.trainable_labels(shapes, cfg.model), cfg.steps)
    target = trainer.abstract_state(cfg, opt, mesh)
    st_sh = jax.tree_util.tree_map(lambda x: x.sharding, target)
    b_sh = sh.batch_sharding(mesh)
    step = jit_step(make_step(cfg.model, opt, mesh), st_sh, b_sh, sh.replicated(mesh))
    batch = abstract_batch(cfg, b_sh)
    rec = {
        "name": "bench_train",
        "model": cfg.model.name,
        "preset": args.preset,
        "batch": cfg.batch_size,
        "batch_per_device": batch_per_device,
        "num_devices": n,
        "mesh": {"data": mesh.shape["data"], "fsdp": mesh.shape["fsdp"]},
        "history": cfg.model.history,
        "remat": cfg.model.backbone.remat,
        "predictor_remat": cfg.model.predictor.remat,
        "scan": bool(getattr(cfg.model.backbone, "scan", False)),
        "attn": args.attn,
        "dtype": args.dtype,
        "depth_loss": cfg.model.loss.lambda_depth > 0,
        "state_bytes_per_device": sh.bytes_per_device(target, st_sh),
    }
    t0 = time.time()
    lowered = step.lower(target, batch)
    rec["lower_s"] = time.time() - t0
    t0 = time.time()
    try:
        compiled = lowered.compile()
    except Exception as e:  # out of memory at compile time (XLA's own limit), unsupported
        rec["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:400]}"
        return rec
    rec["compile_s"] = time.time() - t0
    ma = compiled.memory_analysis()
    if ma is not None:
        for k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes",
                  "alias_size_in_bytes", "generated_code_size_in_bytes"):
            rec[k] = int(getattr(ma, k, 0) or 0)
        rec["total_bytes_per_device"] = (rec["argument_size_in_bytes"] + rec["output_size_in_bytes"]
                                         + rec["temp_size_in_bytes"] - rec["alias_size_in_bytes"])
    per_sample = flops.train_flops_per_sample(cfg.model)
    rec["tflop_per_sample"] = per_sample / 1e12
    if args.analyze:
        return rec
    state = random_state(target)
    host = {k: np.zeros(v.shape, v.dtype) for k, v in batch.items()}
    from gam_jax.models.gam.synthetic import random_batch
    from gam_jax.train.step import model_batch

    real = model_batch(random_batch(cfg.model, cfg.batch_size), cfg.model)
    host = {k: real[k] for k in host}
    gbatch = jax.device_put(host, b_sh)
    for _ in range(args.warmup):
        state, m = compiled(state, gbatch)
    jax.block_until_ready(m)
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        state, m = compiled(state, gbatch)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    rec.update(step_ms=1e3 * med, step_ms_p10=1e3 * float(np.percentile(times, 10)),
               step_ms_p90=1e3 * float(np.percentile(times, 90)), steps_timed=len(times),
               samples_per_s=cfg.batch_size / med, loss=float(m["loss"]))
    peak = flops.peak_flops(jax.devices()[0])
    rec["samples_per_s_per_device"] = rec["samples_per_s"] / n
    rec["mfu"] = per_sample * rec["samples_per_s"] / (peak * n) if peak else None
    stats = jax.devices()[0].memory_stats() or {}
    rec["peak_bytes_in_use"] = stats.get("peak_bytes_in_use")
    return rec


def environment() -> dict:
    import os

    import jax

    d = jax.devices()[0]
    env = {
        "device": getattr(d, "device_kind", str(d)),
        "platform": d.platform,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    try:
        import jaxlib

        env["jaxlib"] = jaxlib.__version__
    except Exception:
        pass
    if d.platform == "gpu":
        import subprocess

        q = "--query-gpu=name,driver_version,clocks.max.sm"
        try:
            env["nvidia_smi"] = subprocess.run(["nvidia-smi", q, "--format=csv,noheader"],
                                               capture_output=True, text=True).stdout.strip()
        except OSError:
            pass
    return env


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="gam-giant-pretrain")
    ap.add_argument("--batch-per-device", type=int, nargs="+", default=[1])
    ap.add_argument("--remat", default="full", choices=("none", "dots_saveable", "full"))
    ap.add_argument("--predictor-remat", default=None, choices=("none", "dots_saveable", "full"))
    ap.add_argument("--scan", action=argparse.BooleanOptionalAction, default=None,
                    help="lax.scan over the DA3 blocks (default: the preset's)")
    ap.add_argument("--attn", default="cudnn", help="attention implementation")
    ap.add_argument("--dtype", default="bfloat16")
    ap.add_argument("--history", type=int, default=4)
    ap.add_argument("--no-depth", action="store_true", help="turn the depth loss off")
    ap.add_argument("--mesh-data", type=int, default=-1)
    ap.add_argument("--mesh-fsdp", type=int, default=1)
    ap.add_argument("--analyze", action="store_true", help="compile only, memory analysis")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--out", default=None, help="JSON file for the records")
    args = ap.parse_args(argv)
    env = environment()
    records = []
    for b in args.batch_per_device:
        rec = {**run_one(args, b), **env}
        records.append(rec)
        print(json.dumps(rec), flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(records, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
