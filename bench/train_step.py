"""One pretraining step of GAM through the trainer's own step and sharding code.

    # GPU timing (random weights in the real shapes), one record per batch size:
    python bench/train_step.py --batch-per-device 8 16 --out /tmp/train.json
    # CPU rehearsal at gam-giant shapes: config, lower, compile, memory analysis, FLOPs,
    # the random state (12.6 GB of host memory), then it stops before the step:
    python bench/train_step.py --rehearse --batch-per-device 8 --attn auto --out /tmp/r.json
    # memory analysis from shapes only, 8 fake CPU devices, FSDP 8:
    XLA_FLAGS="--xla_force_host_platform_device_count=8 \\
      --xla_cpu_scheduler_type=CPU_SCHEDULER_TYPE_MEMORY_OPTIMIZED" \\
    python bench/train_step.py --analyze --mesh-fsdp 8 --batch-per-device 16 --attn chunked

Every stage (config, lower, compile, memory_analysis, flops, state, batch, first_step,
timed_steps, memory_stats) prints a line with the seconds since start and rewrites the
JSON (``bench.stages``), so a run cut at its limit keeps what it reached. Per record:
compile seconds, per-device bytes from XLA's memory analysis, step time (median, p10,
p90), samples/s, model FLOPs per sample (``gam_jax.train.flops``, counted from shapes),
MFU against the card's dense bf16 peak, ``peak_bytes_in_use``, the loss (finite?).

``--wait-for FILE...`` holds a run after its compile until those files exist (or the
deadline nears): ``bench/device_train.sh`` compiles several configurations in parallel
processes and then lets them use the GPU one at a time.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import signal  # noqa: E402

from bench import envinfo  # noqa: E402
from bench.stages import Stages  # noqa: E402
from bench.timing import Deadline  # noqa: E402


def build_config(args, batch: int):
    from gam_jax.train import config as C

    cfg = C.get_config(args.preset)
    m = cfg.model
    bb = dataclasses.replace(
        m.backbone,
        dtype=args.dtype,
        attn_impl=args.attn,
        remat=args.remat,
        **({} if args.scan is None else {"scan": args.scan}),
    )
    pred = dataclasses.replace(
        m.predictor, dtype=args.dtype, attn_impl=args.attn, remat=args.predictor_remat or args.remat
    )
    loss = dataclasses.replace(m.loss, lambda_depth=0.0 if args.no_depth else m.loss.lambda_depth)
    model = m.replace(backbone=bb, predictor=pred, loss=loss, history=args.history or m.history)
    mesh = C.MeshConfig(data=args.mesh_data, fsdp=args.mesh_fsdp)
    return cfg.replace(
        model=model, source="synthetic", batch_size=batch, mesh=mesh, steps=max(args.steps, 1)
    )


def abstract_batch(cfg, sharding):
    """The trainer's own batch guess (:func:`gam_jax.train.precompile.predicted_batch`),
    with the synthetic sample's instruction embeddings standing in for T5's."""
    from gam_jax.models.gam.synthetic import random_batch
    from gam_jax.train.precompile import predicted_batch

    sample = random_batch(cfg.model, 1)
    language = None
    if "language_emb" in sample:
        language = lambda texts: (sample["language_emb"], sample["language_mask"])  # noqa: E731
    return predicted_batch(cfg, language, sharding)


def _memory_analysis(compiled, rec: dict) -> None:
    ma = compiled.memory_analysis()
    if ma is None:
        rec["memory_analysis"] = None
        return
    keys = ("argument", "output", "temp", "alias", "generated_code")
    for k in keys:
        rec[f"{k}_size_in_bytes"] = int(getattr(ma, f"{k}_size_in_bytes", 0) or 0)
    rec["total_bytes_per_device"] = (
        rec["argument_size_in_bytes"]
        + rec["output_size_in_bytes"]
        + rec["temp_size_in_bytes"]
        - rec["alias_size_in_bytes"]
    )


def _wait_for(files: list[str], dl: Deadline, reserve: float) -> str:
    """Blocks until every file exists; returns how it ended."""
    while not all(Path(f).exists() for f in files):
        if dl.left() < reserve:
            return f"gave up waiting ({dl.left():.0f} s left)"
        time.sleep(0.5)
    return "ready"


def run_one(args, batch_per_device: int, run: Stages, dl: Deadline, env: dict) -> dict:
    import jax
    import numpy as np

    from bench.fill import random_train_state
    from gam_jax.models.gam import GAM
    from gam_jax.train import flops, optim, trainer
    from gam_jax.train import sharding as sh
    from gam_jax.train import state as state_lib
    from gam_jax.train.step import jit_step, make_step

    rec = run.new_record(name="bench_train", preset=args.preset, tag=args.tag, **env)
    n = jax.device_count()
    with run.stage("config", rec):
        cfg = build_config(args, batch_per_device * n)
        mesh = sh.make_mesh(cfg.mesh)
        shapes = GAM(cfg.model).param_shapes()
        opt = optim.make(cfg.optim, state_lib.trainable_labels(shapes, cfg.model), cfg.steps)
        target = trainer.abstract_state(cfg, opt, mesh)
        st_sh = jax.tree_util.tree_map(lambda x: x.sharding, target)
        b_sh = sh.batch_sharding(mesh)
        step = jit_step(make_step(cfg.model, opt, mesh), st_sh, b_sh, sh.replicated(mesh))
        batch = abstract_batch(cfg, b_sh)
        rec.update(
            model=cfg.model.name,
            batch=cfg.batch_size,
            batch_per_device=batch_per_device,
            num_devices=n,
            mesh={"data": mesh.shape["data"], "fsdp": mesh.shape["fsdp"]},
            history=cfg.model.history,
            image_size=cfg.model.image_size,
            views=cfg.model.views,
            remat=cfg.model.backbone.remat,
            predictor_remat=cfg.model.predictor.remat,
            scan=bool(getattr(cfg.model.backbone, "scan", False)),
            attn=args.attn,
            dtype=args.dtype,
            depth_loss=cfg.model.loss.lambda_depth > 0,
            state_leaves=len(jax.tree_util.tree_leaves(target)),
            state_bytes_per_device=sh.bytes_per_device(target, st_sh),
        )
    run.say(
        f"{rec['model']} batch {rec['batch']} ({batch_per_device}/device on {n}) scan "
        f"{rec['scan']} remat {rec['remat']} attn {args.attn}: state "
        f"{rec['state_bytes_per_device'] / 2**30:.2f} GiB/device in {rec['state_leaves']} leaves"
    )
    with run.stage("lower", rec):
        lowered = step.lower(target, batch)
    with run.stage("compile", rec):
        compiled = lowered.compile()
    if args.compiled_flag:
        Path(args.compiled_flag).touch()
    with run.stage("memory_analysis", rec, soft=True):
        _memory_analysis(compiled, rec)
        if rec.get("total_bytes_per_device"):
            run.say(f"XLA memory analysis: {rec['total_bytes_per_device'] / 2**30:.2f} GiB/device")
    with run.stage("flops", rec, soft=True):
        per_sample = flops.train_flops_per_sample(cfg.model)
        rec["tflop_per_sample"] = per_sample / 1e12
        run.say(f"model FLOPs: {rec['tflop_per_sample']:.3f} TFLOP per sample")
    if args.analyze:
        return rec
    if args.wait_for:
        with run.stage("wait", rec):
            rec["wait"] = _wait_for(args.wait_for, dl, reserve=args.step_reserve)
        if rec["wait"] != "ready":
            rec["error"] = f"wait: {rec['wait']}"
            run.save()
            return rec
    with run.stage("state", rec):
        state = random_train_state(target)
        jax.block_until_ready(state)
    if args.rehearse:
        rec["steps"] = f"not run: --rehearse on {jax.devices()[0].platform}"
        run.say(rec["steps"])
        run.save()
        return rec
    with run.stage("batch", rec):
        from gam_jax.models.gam.synthetic import random_batch
        from gam_jax.train.step import model_batch

        real = model_batch(random_batch(cfg.model, cfg.batch_size), cfg.model)
        gbatch = jax.device_put({k: real[k] for k in batch}, b_sh)
    with run.stage("first_step", rec):
        state, m = compiled(state, gbatch)
        rec["first_loss"] = float(m["loss"])
    times: list[float] = []
    with run.stage("timed_steps", rec):
        for i in range(args.warmup + args.steps):
            last = times[-1] if times else 30.0
            if dl.left() < last + args.margin:
                rec["timed_steps_note"] = f"stopped after {len(times)} steps: deadline"
                break
            t0 = time.perf_counter()
            state, m = compiled(state, gbatch)
            jax.block_until_ready(m)
            if i >= args.warmup:
                times.append(time.perf_counter() - t0)
        if times:
            med = float(np.median(times))
            rec.update(
                step_ms=1e3 * med,
                step_ms_p10=1e3 * float(np.percentile(times, 10)),
                step_ms_p90=1e3 * float(np.percentile(times, 90)),
                steps_timed=len(times),
                samples_per_s=cfg.batch_size / med,
                samples_per_s_per_device=cfg.batch_size / med / n,
                loss=float(m["loss"]),
                finite=bool(m["finite"]),
            )
            peak = flops.peak_flops(jax.devices()[0])
            rec["peak_flops_per_device"] = peak
            if peak and "tflop_per_sample" in rec:
                rec["mfu"] = rec["tflop_per_sample"] * 1e12 * rec["samples_per_s"] / (peak * n)
    if times:
        mfu = f"{100 * rec['mfu']:.1f}%" if rec.get("mfu") else "n/a"
        run.say(
            f"step {rec['step_ms']:.1f} ms (p10 {rec['step_ms_p10']:.1f}, p90 "
            f"{rec['step_ms_p90']:.1f}, {len(times)} steps), {rec['samples_per_s']:.2f} samples/s,"
            f" MFU {mfu}, loss {rec['loss']:.4f} finite {rec['finite']}"
        )
    with run.stage("memory_stats", rec, soft=True):
        stats = jax.devices()[0].memory_stats() or {}
        rec["peak_bytes_in_use"] = stats.get("peak_bytes_in_use")
        rec["bytes_limit"] = stats.get("bytes_limit")
        if rec["peak_bytes_in_use"]:
            run.say(f"peak_bytes_in_use {rec['peak_bytes_in_use'] / 2**30:.2f} GiB")
    return rec


def _on_sigterm(signum, frame):  # timeout(1) sends SIGTERM: record where it stopped
    raise SystemExit(128 + signum)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--preset", default="gam-giant-pretrain")
    ap.add_argument("--batch-per-device", type=int, nargs="+", default=[1])
    ap.add_argument("--remat", default="full", choices=("none", "dots_saveable", "full"))
    ap.add_argument("--predictor-remat", default=None, choices=("none", "dots_saveable", "full"))
    ap.add_argument(
        "--scan",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="lax.scan over the DA3 blocks (default: the preset's)",
    )
    ap.add_argument(
        "--attn", default="auto", help="attention implementation (auto: cuDNN where it runs)"
    )
    ap.add_argument("--dtype", default="bfloat16")
    ap.add_argument("--history", type=int, default=None, help="default: the preset's")
    ap.add_argument("--no-depth", action="store_true", help="turn the depth loss off")
    ap.add_argument("--mesh-data", type=int, default=-1)
    ap.add_argument("--mesh-fsdp", type=int, default=1)
    ap.add_argument("--analyze", action="store_true", help="compile only, memory analysis")
    ap.add_argument("--rehearse", action="store_true", help="everything up to the step (CPU)")
    ap.add_argument("--steps", type=int, default=10, help="timed steps (fewer near the deadline)")
    ap.add_argument("--warmup", type=int, default=2, help="steps after the first, untimed")
    ap.add_argument("--seconds", type=float, default=1e9, help="budget; $BENCH_DEADLINE wins")
    ap.add_argument("--margin", type=float, default=10.0, help="s kept free at the deadline")
    ap.add_argument("--step-reserve", type=float, default=60.0, help="s a run needs after waiting")
    ap.add_argument(
        "--wait-for", nargs="*", default=[], help="files that must exist before the state"
    )
    ap.add_argument("--compiled-flag", default=None, help="file touched after the compile")
    ap.add_argument("--cache-dir", default="", help="JAX persistent compilation cache ('' = off)")
    ap.add_argument("--tag", default="", help="label stored in the records")
    ap.add_argument("--out", default=None, help="JSON file, rewritten after every stage")
    ap.add_argument("--log", default=None, help="progress log file (default: OUT with .log)")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, _on_sigterm)
    dl = Deadline.from_env(args.seconds)
    log = args.log or (str(Path(args.out).with_suffix(".log")) if args.out else None)
    run = Stages(args.out, log)
    run.say(f"bench/train_step.py {' '.join(argv if argv is not None else sys.argv[1:])}")

    import jax

    if args.cache_dir:
        jax.config.update("jax_compilation_cache_dir", args.cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    env = envinfo.environment(("jax",))
    run.say(f"{jax.device_count()} x {jax.devices()[0].device_kind} ({env.get('device', '?')})")
    for b in args.batch_per_device:
        try:
            run_one(args, b, run, dl, env)
        except SystemExit:
            run.save()
            raise
        except Exception:  # recorded by the stage; go on with the next batch size
            pass
    run.save()
    return 0 if all("error" not in r for r in run.records) else 1


if __name__ == "__main__":
    sys.exit(main())
