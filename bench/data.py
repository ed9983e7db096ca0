"""Throughput of the host data pipeline: frames/s and samples/s per core, by stage.

    python bench/data.py                       # synthetic 224x224 mixture
    python bench/data.py --data-dir ~/tensorflow_datasets \\
        --datasets bridge_dataset fractal20220817_data mimicgen_stack_d1

Without ``--data-dir`` it writes (once, into ``--work-dir``) a mixture of pre-resized
224x224 JPEG datasets: two OXE schemas (taco_play, viola; two views, no depth) and two
sim-layout datasets with depth (MimicGen and RoboCasa365 groups), sampled 0.72 / 0.18 /
0.10. Frames are synthetic scenes (``gam_jax.data.fixtures.images``), not recordings.

A canonical frame is one 224x224 output image: a sample has (H + 1) x 2 of them.
"Per core" is reported two ways: wall-clock rate / the cores this process may use
(``os.sched_getaffinity``: ``taskset -c 0`` gives the one-core rate directly), and frames per
CPU-second of this process (less sensitive to other jobs sharing the cores). Stages:

* ``encoded``: read, standardise, normalise, window, mix, shuffle (frames still JPEG);
* ``decode``: + decode and resize only (no augmentation), no depth;
* ``host_aug``: + the paper's augmentation on the host, no depth;
* ``host_aug_depth``: + depth targets (sim datasets) with the same geometry;
* ``device_split``: host part of ``on_device`` mode (rotation and jitter left to jit);
* ``jit_finish_cpu``: that jitted finish (``gam_jax.data.jit_augment``) on the CPU.

``--backends tfds grain`` also runs the Grain backend (``DataConfig.backend="grain"``)
on the same episodes, converted once into episode records in ArrayRecord
(``gam_jax.data.to_arrayrecord``, under ``--work-dir``): stages ``grain_decode``,
``grain_host_aug``, ``grain_host_aug_depth`` and ``grain_device_split`` mirror the ones
above, decoding in Grain's reader threads of this process (so CPU seconds count them).

Results go to ``--out`` (JSON with the machine, versions, date and load average).
"""

from __future__ import annotations

import dataclasses
import datetime
import gc
import json
import os
import platform
import resource
import shutil
import time
from pathlib import Path

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    data_dir: str | None = None
    datasets: tuple[str, ...] = ()
    work_dir: str = "~/.cache/gam_jax/bench_data"
    seconds: float = 20.0
    batch_size: int = 16
    shuffle_buffer: int = 1000
    H: int = 4
    C: int = 8
    out: str | None = None
    skip_ops: bool = False
    backends: tuple[str, ...] = ("tfds",)
    """``tfds`` (the tf.data path) and/or ``grain`` (Grain over ArrayRecord)."""
    grain_threads: int = 0
    """Grain reader threads (0: one per visible core; more only contend on a busy host)."""


SYNTH = {"taco_play": 24, "viola": 24, "mimicgen_bench": 16, "robocasa365_bench": 12}


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def synthetic(work_dir: Path, T: int = 60) -> Path:
    """Writes the synthetic 224x224 mixture once; returns its data dir."""
    from gam_jax.data.fixtures import oxe, sim

    root = work_dir / "synthetic224"
    done = root / "DONE"
    if done.is_file():
        return root
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    for i, (name, n_eps) in enumerate(SYNTH.items()):
        lengths = tuple(T - 10 + (k * 7) % 21 for k in range(n_eps))
        if name in oxe.SCHEMAS:
            schema = oxe.SCHEMAS[name]
            schema = dataclasses.replace(schema, images={k: (224, 224) for k in schema.images})
            oxe.write(schema, root, lengths, seed=i + 1)
        else:
            sim.write(root, name, lengths, size=224, seed=i + 1)
    shutil.rmtree(root / "downloads", ignore_errors=True)
    done.write_text("ok\n")
    return root


def _uptime() -> str:
    """``uptime``'s line: the host is shared, so every record says how busy it was."""
    import subprocess

    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return f"load average {os.getloadavg()}"


class Meter:
    """Counts samples over a time window: wall, process CPU, peak RSS."""

    def __init__(self):
        import psutil

        self.proc = psutil.Process()
        self.peak = 0

    def run(self, step, seconds: float, warmup: int = 2, window: float = 5.0) -> dict:
        """Totals over ``seconds`` and the best ``window``-second slice (least disturbed
        by other jobs on shared cores)."""
        for _ in range(warmup):
            step()
        n, w0, c0 = 0, time.perf_counter(), time.process_time()
        best, wn, ww, wc = 0.0, 0, w0, c0
        while time.perf_counter() - w0 < seconds:
            k = step()
            n, wn = n + k, wn + k
            self.peak = max(self.peak, self.proc.memory_info().rss)
            now = time.perf_counter()
            if now - ww >= window:
                best = max(best, wn / max(time.process_time() - wc, 1e-9))
                wn, ww, wc = 0, now, time.process_time()
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        best = best or n / max(cpu, 1e-9)
        return {"samples": n, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2), "best_window": best}


def rates(m: dict, frames_per_sample: int, cores: int) -> dict:
    wall_rate = m["samples"] / m["wall_s"]
    cpu_rate = m["samples"] / max(m["cpu_s"], 1e-9)
    best = m.pop("best_window")
    return {
        **m,
        "samples_per_s": round(wall_rate, 1),
        "frames_per_s": round(wall_rate * frames_per_sample, 1),
        "frames_per_s_per_core_wall": round(wall_rate * frames_per_sample / cores, 1),
        "frames_per_cpu_s": round(cpu_rate * frames_per_sample, 1),
        "frames_per_cpu_s_best_5s": round(best * frames_per_sample, 1),
        "samples_per_cpu_s": round(cpu_rate, 2),
        "cpu_ms_per_frame": round(1000.0 / (cpu_rate * frames_per_sample), 3),
    }


def op_costs(seconds: float = 2.0) -> dict:
    """CPU milliseconds per 224x224 frame of the main per-frame operations."""
    from gam_jax.data import augment as A
    from gam_jax.data.fixtures.images import scene
    from gam_jax.data.tf_setup import tf

    t = tf()
    imgs = np.stack([scene(224, 224, i) for i in range(10)])
    enc = t.stack([t.io.encode_jpeg(x, quality=95) for x in imgs])
    f32 = t.constant(imgs.astype(np.float32) / 255.0)
    crop = f32[:, :212, :212]
    cfg = A.AugmentConfig()
    u = t.random.uniform([10, 4])
    valid = t.ones([10], t.bool)

    def per_frame(fn):
        return lambda x: t.stack([fn(x[i]) for i in range(10)])

    ops = {
        "decode_jpeg": (per_frame(lambda s: t.io.decode_jpeg(s, channels=3)), enc, False),
        "jpeg_q95_round_trip": (
            per_frame(lambda x: t.image.adjust_jpeg_quality(x, 95)),
            t.constant(imgs),
            False,
        ),
        "bicubic_tf_212_to_224": (per_frame(lambda x: A.resize_bicubic(x, 224, "tf")), crop, False),
        "bicubic_torch_212_to_224": (
            per_frame(lambda x: A.resize_bicubic(x, 224, "torch")),
            crop,
            False,
        ),
        "rotate_xla": (lambda x: A.rotate(x, 3.0), f32, True),
        "color_jitter_xla": (lambda x: A.color_jitter(x, u, cfg), f32, True),
        "color_jitter_no_xla": (lambda x: A.color_jitter(x, u, cfg), f32, False),
        # What the pipeline runs per view: uint8 in, uint8 out, own compiled calls.
        "finish_external_rotate_jitter": (
            lambda x: A._view_finisher(cfg, True, True)(x, valid, 3.0, u),
            t.constant(imgs),
            None,
        ),
        "finish_wrist_jitter": (
            lambda x: A._view_finisher(cfg, True, False)(x, valid, 3.0, u),
            t.constant(imgs),
            None,
        ),
    }
    out = {}
    for name, (fn, arg, xla) in ops.items():
        g = fn if xla is None else t.function(fn, jit_compile=xla, autograph=False)
        g(arg)
        n, c0, w0 = 0, time.process_time(), time.perf_counter()
        while time.perf_counter() - w0 < seconds:
            g(arg)
            n += 10
        out[name] = round((time.process_time() - c0) / n * 1000, 3)
    return out


def _counter(dataset):
    """A step function pulling one element of ``dataset`` (counts 1 sample)."""
    it = iter(dataset)

    def step():
        next(it)
        return 1

    return step


def grain_stages(args: Args, base, data_dir: Path, names, work: Path, variants, meter, fps, cores):
    """The Grain backend's stages on ``names`` (converted to ArrayRecord once)."""
    from gam_jax.data import episode_record, grain_pipeline, rlds
    from gam_jax.data.errors import DataError
    from gam_jax.data.grain_loader import GrainLoader
    from gam_jax.data.to_arrayrecord import convert

    ar = work / "arrayrecord" / data_dir.name
    for name in names:
        try:
            episode_record.dataset_dir(ar, name)
        except DataError:
            print(f"converting {name} to ArrayRecord ...", flush=True)
            convert(rlds.dataset_dir(data_dir, name), ar, name=name, progress=False)
    threads = args.grain_threads or cores
    gbase = dataclasses.replace(base, backend="grain", data_dir=str(ar), parallel=threads)
    sources = grain_pipeline.open_sources(gbase)
    stages, ckpt = {}, {}
    for name, kw in variants.items():
        print(f"stage grain_{name} ...", flush=True)
        cfg = dataclasses.replace(gbase, **kw)
        loader = GrainLoader(
            grain_pipeline.build(cfg, sources=sources, process_index=0, process_count=1)
        )

        def step(loader=loader):
            return len(next(loader)["dataset_id"])

        stages[f"grain_{name}"] = rates(meter.run(step, args.seconds), fps, cores)
        stages[f"grain_{name}"]["skipped"] = dict(loader.skipped)
        stages[f"grain_{name}"]["peak_rss_mb"] = round(meter.peak / 2**20, 1)
        if not ckpt:
            path = work / "grain_ckpt_probe"
            loader.save(path)
            ckpt = {"bytes": sum(f.stat().st_size for f in path.rglob("*") if f.is_file())}
            shutil.rmtree(path, ignore_errors=True)
        del loader, step
        gc.collect()
        meter.peak = 0
    ckpt["reader_threads"] = threads
    return stages, ckpt, {s.name: round(s.probability, 4) for s in sources}


def main(args: Args) -> dict:
    from gam_jax.data import jit_augment, pipeline
    from gam_jax.data.augment import AugmentConfig
    from gam_jax.data.config import DataConfig, MixtureConfig
    from gam_jax.data.loader import Loader
    from gam_jax.data.window import WindowConfig

    unknown = sorted(set(args.backends) - {"tfds", "grain"})
    if unknown or "tfds" not in args.backends:
        raise SystemExit(f"--backends takes tfds [grain] (tfds always runs), got {args.backends}")
    uptime_start = _uptime()
    work = Path(args.work_dir).expanduser()
    if args.data_dir:
        data_dir, names = Path(args.data_dir).expanduser(), args.datasets
        if not names:
            raise SystemExit("--datasets is required with --data-dir")
    else:
        data_dir, names = synthetic(work), tuple(SYNTH)
    cores = (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    )
    base = DataConfig(
        mixture=MixtureConfig(datasets=names),
        data_dir=str(data_dir),
        stats_dir=str(work / "stats"),
        window=WindowConfig(H=args.H, C=args.C),
        batch_size=args.batch_size,
        shuffle_buffer=args.shuffle_buffer,
    )
    sources = pipeline.open_sources(base)
    fps = (args.H + 1) * 2
    meter = Meter()
    stages = {}

    print("stage encoded ...", flush=True)
    stages["encoded"] = rates(
        meter.run(_counter(pipeline.encoded_samples(sources, base)), args.seconds), fps, cores
    )
    stages["encoded"]["peak_rss_mb"] = round(meter.peak / 2**20, 1)
    gc.collect()
    meter.peak = 0

    variants = {
        "decode": dict(augment=AugmentConfig.none(), depth="never"),
        "host_aug": dict(augment=AugmentConfig(), depth="never"),
        "host_aug_depth": dict(augment=AugmentConfig(), depth="auto"),
        "device_split": dict(augment=AugmentConfig(on_device=True), depth="auto"),
    }
    last = None
    for name, kw in variants.items():
        print(f"stage {name} ...", flush=True)
        cfg = dataclasses.replace(base, **kw)
        loader = Loader(pipeline.build(cfg, sources=sources))

        def step(loader=loader):
            nonlocal last
            last = next(loader)
            return len(last["dataset_id"])

        stages[name] = rates(meter.run(step, args.seconds), fps, cores)
        stages[name]["skipped"] = dict(loader.skipped)
        stages[name]["peak_rss_mb"] = round(meter.peak / 2**20, 1)
        # One pipeline lives at a time (each holds its own shuffle buffer).
        del loader, step
        gc.collect()
        meter.peak = 0

    print("stage jit_finish_cpu ...", flush=True)
    import jax

    aug_cfg = AugmentConfig(on_device=True)
    batch = {k: v for k, v in last.items() if k != "language"}
    fn = jax.jit(lambda b: jit_augment.apply(b, aug_cfg))
    jax.block_until_ready(fn(batch))
    stages["jit_finish_cpu"] = rates(
        meter.run(
            lambda: (jax.block_until_ready(fn(batch)), len(batch["dataset_id"]))[1], args.seconds
        ),
        fps,
        cores,
    )

    print("iterator checkpoint size ...", flush=True)
    det = dataclasses.replace(
        base, deterministic=True, shuffle_buffer=min(args.shuffle_buffer, 500)
    )
    loader = Loader(pipeline.build(det, sources=sources))
    for _ in range(3):
        next(loader)
    path = work / "ckpt_probe"
    loader.save(path)
    size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    ckpt = {
        "shuffle_buffer": det.shuffle_buffer,
        "bytes": size,
        "bytes_per_buffered_sample": size // det.shuffle_buffer,
    }
    shutil.rmtree(path, ignore_errors=True)

    grain_ckpt, grain_mixture = None, None
    if "grain" in args.backends:
        g, grain_ckpt, grain_mixture = grain_stages(
            args, base, data_dir, names, work, variants, meter, fps, cores
        )
        stages.update(g)

    import tensorflow as tf
    import tensorflow_datasets as tfds

    result = {
        "name": "data_cpu",
        "card": f"CPU: {_cpu_name()} ({cores} cores visible), no accelerator",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "versions": {
            "python": platform.python_version(),
            "tensorflow": tf.__version__,
            "tensorflow_datasets": tfds.__version__,
            "jax": jax.__version__,
            "numpy": np.__version__,
        },
        "cpu_count": cores,
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
        "mixture": {s.name: round(s.probability, 4) for s in sources},
        "data": "synthetic 224x224 JPEG (q95) scenes" if not args.data_dir else str(data_dir),
        "frames_per_sample": fps,
        "window": {"H": args.H, "C": args.C},
        "batch_size": args.batch_size,
        "shuffle_buffer": args.shuffle_buffer,
        "stages": stages,
        "iterator_checkpoint": ckpt,
        "uptime_at_start": uptime_start,
        "uptime_at_end": _uptime(),
        # ru_maxrss is KiB on Linux: the whole run, all stages and the synthetic writer.
        "peak_rss_mb_process": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "target": ">= 400 canonical 224x224 frames/s per core, pre-resized JPEG, augmentation on",
    }
    if "grain" in args.backends:
        import grain

        result["name"] = "data_grain_cpu"
        result["versions"]["grain"] = grain.__version__ if hasattr(grain, "__version__") else ""
        result["grain_iterator_checkpoint"] = grain_ckpt
        result["grain_mixture"] = grain_mixture
    if not args.skip_ops:
        print("per-op costs ...", flush=True)
        result["ops_cpu_ms_per_frame"] = op_costs()
    return result


def report(r: dict) -> None:
    print(f"\n{r['card']}; load average {r['load_average_at_end']}")
    head = ("stage", "samples/s", "frames/s", "fr/s/core", "fr/CPU-s", "best 5s", "ms/frame")
    print(f"{head[0]:<16}" + "".join(f"{h:>11}" for h in head[1:]))
    keys = ("samples_per_s", "frames_per_s", "frames_per_s_per_core_wall", "frames_per_cpu_s")
    for name, s in r["stages"].items():
        vals = [s[k] for k in keys] + [s["frames_per_cpu_s_best_5s"], s["cpu_ms_per_frame"]]
        print(f"{name:<16}" + "".join(f"{v:>11}" for v in vals))
    peaks = {k: v.get("peak_rss_mb") for k, v in r["stages"].items()}
    print(f"peak RSS per stage (MiB) {peaks}; whole run {r['peak_rss_mb_process']} MiB")
    print(f"iterator checkpoint {r['iterator_checkpoint']}")
    if "grain_iterator_checkpoint" in r:
        print(f"grain iterator checkpoint {r['grain_iterator_checkpoint']}")
    print(f"uptime at start: {r['uptime_at_start']}\nuptime at end:   {r['uptime_at_end']}")
    for k, v in r.get("ops_cpu_ms_per_frame", {}).items():
        print(f"  op {k:<28}{v:>8} CPU ms/frame")


if __name__ == "__main__":
    a = tyro.cli(Args)
    res = main(a)
    report(res)
    if a.out:
        out = Path(a.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(".tmp")
        tmp.write_text(json.dumps(res, indent=1) + "\n")
        tmp.replace(out)
        print(f"wrote {out}")
