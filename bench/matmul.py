"""Why does a bf16 8192^3 matmul run slower through JAX than through PyTorch?

    python bench/matmul.py --out bench/results/matmul_h100.json
    python bench/matmul.py --size 256 --iters 5 --model-shapes ""   # CPU smoke test

XLA flags are read once per process, so the parent starts one worker process per flag
set (``--flag-sets``); each worker times JAX and PyTorch alternately in the same process
on the same random bf16 inputs (never zeros):

* ``per_call``: each jitted call timed alone (host clock around call + block_until_ready);
* ``async_loop``: ``iters`` calls dispatched back to back, one block at the end;
* ``fori_loop``: ``iters`` chained matmuls ``x <- x @ b`` inside one jit;
* ``marginal``: fori_loop at two lengths, ``(t(n2) - t(n1)) / (n2 - n1)``: pure device
  time per matmul with launch and sync overheads cancelled (what CUDA events give);
* PyTorch: ``torch.matmul`` timed with CUDA events (a loop, and per call), plus the
  kernel name from the profiler; JAX's choice (cuBLAS custom call or Triton fusion) is
  read from the optimised HLO.

``--model-shapes`` times GAM-Giant's own GEMM shapes (M = tokens) the same way, rotating
through enough weight buffers to exceed L2. ``nvidia-smi -q -d CLOCK`` is recorded before
and after, and SM clock / power are sampled during every timed section.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import envinfo  # noqa: E402
from bench.stages import say  # noqa: E402
from bench.timing import ClockSampler, stats_ms  # noqa: E402

FLAG_SETS = {
    "default": "",
    "no_triton_gemm": "--xla_gpu_enable_triton_gemm=false",
    "autotune_0": "--xla_gpu_autotune_level=0",
    "cublaslt": "--xla_gpu_enable_cublaslt=true",
}
# GAM-Giant GEMMs at batch 1 (M = 514 tokens: 2 views x 257) and batch 64 (M = 16448):
# qkv, attention out-projection, SwiGLU w12 and w3 of the DA3 blocks, predictor w_gate.
MODEL_SHAPES = "514x1536x4608,514x1536x1536,514x1536x8192,514x4096x1536,16448x1536x4608"
L2_BYTES = 50 * 2**20


def _weight_buffers(k: int, n: int) -> int:
    """How many (k, n) bf16 weights to rotate through so they do not sit in L2."""
    return min(64, max(1, -(-2 * L2_BYTES // (k * n * 2))))


def _shape_row(m: int, k: int, n: int, reps: int, seconds: float) -> dict:
    flops = 2 * m * k * n
    return {"m": m, "k": k, "n": n, "weight_buffers": reps, "ms": seconds * 1e3,
            "tflops": flops / seconds / 1e12}  # fmt: skip


def _parse_shapes(text: str) -> list[tuple[int, int, int]]:
    out = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        try:
            m, k, n = (int(v) for v in item.lower().split("x"))
        except ValueError:
            raise SystemExit(
                f"--model-shapes: {item!r} is not MxKxN (e.g. 514x1536x4608)"
            ) from None
        out.append((m, k, n))
    return out


# ----------------------------------------------------------------------------- JAX
def _jax_hlo_summary(compiled) -> dict:
    """Which GEMM implementation XLA chose, read from the optimised HLO."""
    text = compiled.as_text()
    targets = sorted(set(re.findall(r'custom_call_target="([^"]+)"', text)))
    lines = [
        ln.strip()[:400]
        for ln in text.splitlines()
        if ("custom-call" in ln or "triton" in ln.lower() or "__cublas" in ln) and "=" in ln
    ]
    return {
        "custom_call_targets": targets,
        "triton_gemm": "triton" in text.lower(),
        "cublas": any("cublas" in t.lower() for t in targets),
        "gemm_lines": lines[:6],
    }


def _jax_square(n: int, iters: int, rounds: int) -> dict:
    import jax
    import jax.numpy as jnp

    ka, kb = jax.random.split(jax.random.key(0))
    a = jax.jit(lambda k: jax.random.normal(k, (n, n), jnp.bfloat16))(ka)
    # b ~ N(0, 1/n): the chained x <- x @ b of the fori_loop keeps its scale.
    b = jax.jit(lambda k: (jax.random.normal(k, (n, n)) / n**0.5).astype(jnp.bfloat16))(kb)
    jax.block_until_ready((a, b))
    flops = 2 * n**3
    tf = lambda s: flops / s / 1e12
    res: dict = {"size": n, "flops": flops}

    f = jax.jit(lambda x, y: x @ y)
    t0 = time.perf_counter()
    compiled = f.lower(a, b).compile()
    res["compile_s"] = time.perf_counter() - t0
    res["hlo"] = _jax_hlo_summary(compiled)
    cold = []
    for _ in range(10):  # straight after compile: module load, clock ramp
        t0 = time.perf_counter()
        compiled(a, b).block_until_ready()
        cold.append(time.perf_counter() - t0)
    res["cold_first_10"] = {**stats_ms(cold), "first_ms": cold[0] * 1e3}
    for _ in range(10):
        compiled(a, b).block_until_ready()

    def per_call():
        ts = []
        for _ in range(iters):
            t0 = time.perf_counter()
            compiled(a, b).block_until_ready()
            ts.append(time.perf_counter() - t0)
        return ts

    def async_loop(fn):
        t0 = time.perf_counter()
        out = None
        for _ in range(iters):
            out = fn(a, b)
        out.block_until_ready()
        return (time.perf_counter() - t0) / iters

    @functools.cache
    def chain(length):  # one compile per length, reused by every round
        g = jax.jit(lambda x, y: jax.lax.fori_loop(0, length, lambda i, c: c @ y, x))
        g(a, b).block_until_ready()  # compile + warm-up
        return g

    def fori(length):
        g = chain(length)
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            g(a, b).block_until_ready()
            ts.append(time.perf_counter() - t0)
        return float(sorted(ts)[len(ts) // 2])

    f32 = jax.jit(lambda x, y: jnp.dot(x, y, preferred_element_type=jnp.float32))
    f32(a, b).block_until_ready()

    n1, n2 = max(2, iters // 5), iters
    res["rounds"] = []
    for r in range(rounds):
        with ClockSampler() as clocks:
            pc = stats_ms(per_call())
            al = async_loop(compiled)
            t1, t2 = fori(n1), fori(n2)
            a32 = async_loop(f32)
        marginal = (t2 - t1) / (n2 - n1)
        res["rounds"].append(
            {
                "round": r,
                "per_call": {**pc, "tflops_median": tf(pc["median_ms"] / 1e3)},
                "async_loop": {"ms": al * 1e3, "tflops": tf(al)},
                "fori_loop": {"n": n2, "ms": t2 / n2 * 1e3, "tflops": tf(t2 / n2)},
                "marginal": {"n1": n1, "n2": n2, "ms": marginal * 1e3, "tflops": tf(marginal)},
                "async_loop_f32_out": {"ms": a32 * 1e3, "tflops": tf(a32)},
                "clocks": clocks.summary(),
            }
        )
    return res


def _jax_model_shapes(shapes, iters: int) -> list[dict]:
    import jax
    import jax.numpy as jnp

    out = []
    f = jax.jit(lambda x, w: x @ w)
    for m, k, n in shapes:
        reps = _weight_buffers(k, n)
        keys = jax.random.split(jax.random.key(1), reps + 1)
        gen = jax.jit(
            lambda key, shape: jax.random.normal(key, shape, jnp.bfloat16), static_argnums=1
        )
        x = gen(keys[0], (m, k))
        ws = [gen(kk, (k, n)) for kk in keys[1:]]
        jax.block_until_ready((x, ws))
        for w in ws:
            f(x, w).block_until_ready()
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            y = None
            for i in range(iters):
                y = f(x, ws[i % reps])
            y.block_until_ready()
            ts.append((time.perf_counter() - t0) / iters)
        out.append(_shape_row(m, k, n, reps, sorted(ts)[1]))
    return out


# --------------------------------------------------------------------------- torch
def _torch_square(n: int, iters: int) -> dict:
    import torch

    cuda = torch.cuda.is_available()
    dev = "cuda" if cuda else "cpu"
    g = torch.Generator(device=dev).manual_seed(0)
    a = torch.randn(n, n, device=dev, dtype=torch.bfloat16, generator=g)
    b = torch.randn(n, n, device=dev, dtype=torch.bfloat16, generator=g)
    flops = 2 * n**3
    res: dict = {
        "size": n,
        "device": dev,
        "allow_bf16_reduced_precision_reduction": (
            torch.backends.cuda.matmul.allow_bf16_reduced_precision_reduction
        ),
    }
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    for _ in range(10):
        torch.matmul(a, b)
    sync()
    with ClockSampler() as clocks:
        if cuda:
            loops = []
            for _ in range(3):
                start, end = (
                    torch.cuda.Event(enable_timing=True),
                    torch.cuda.Event(enable_timing=True),
                )
                start.record()
                for _ in range(iters):
                    torch.matmul(a, b)
                end.record()
                end.synchronize()
                loops.append(start.elapsed_time(end) / iters / 1e3)
            per = []
            for _ in range(iters):
                start, end = (
                    torch.cuda.Event(enable_timing=True),
                    torch.cuda.Event(enable_timing=True),
                )
                start.record()
                torch.matmul(a, b)
                end.record()
                end.synchronize()
                per.append(start.elapsed_time(end) / 1e3)
        else:  # CPU smoke test: host clock
            loops, per = [], []
            for _ in range(3):
                t0 = time.perf_counter()
                for _ in range(iters):
                    torch.matmul(a, b)
                loops.append((time.perf_counter() - t0) / iters)
    t = sorted(loops)[1]
    res["events_loop"] = {"ms": t * 1e3, "tflops": flops / t / 1e12}
    if per:
        s = stats_ms(per)
        res["events_per_call"] = {**s, "tflops_median": flops / (s["median_ms"] / 1e3) / 1e12}
    res["clocks"] = clocks.summary()
    if cuda:
        try:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CUDA]) as prof:
                for _ in range(3):
                    torch.matmul(a, b)
                sync()
            names = [e.key for e in prof.key_averages()]
            res["kernels"] = [k for k in names if "gemm" in k.lower() or "nvjet" in k.lower()][:3]
            res["kernels"] = res["kernels"] or names[:3]
        except Exception as e:  # the profiler is a nice-to-have here
            res["kernels"] = f"profiler failed: {type(e).__name__}: {e}"
    return res


def _torch_model_shapes(shapes, iters: int) -> list[dict]:
    import torch

    if not torch.cuda.is_available():
        return []
    out = []
    for m, k, n in shapes:
        reps = _weight_buffers(k, n)
        x = torch.randn(m, k, device="cuda", dtype=torch.bfloat16)
        ws = [torch.randn(k, n, device="cuda", dtype=torch.bfloat16) for _ in range(reps)]
        for w in ws:
            x @ w
        ts = []
        for _ in range(3):
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            start.record()
            for i in range(iters):
                x @ ws[i % reps]
            end.record()
            end.synchronize()
            ts.append(start.elapsed_time(end) / iters / 1e3)
        out.append(_shape_row(m, k, n, reps, sorted(ts)[1]))
    return out


def worker(args) -> dict:
    """One flag set: JAX and PyTorch alternately, same process, same card."""
    import jax

    res = {"flag_set": args.worker, "xla_flags": os.environ.get("XLA_FLAGS", "")}
    res["software"] = envinfo.software(("jax", "torch"))
    res["jax_devices"] = [str(d) for d in jax.devices()]
    res["jax"] = _jax_square(args.size, args.iters, rounds=2)
    res["torch"] = [_torch_square(args.size, args.iters)]
    res["jax_repeat"] = _jax_square(args.size, args.iters, rounds=1)  # drift check
    res["torch"].append(_torch_square(args.size, args.iters))
    shapes = _parse_shapes(args.model_shapes)
    if shapes:
        res["jax_model_shapes"] = _jax_model_shapes(shapes, args.shape_iters)
        res["torch_model_shapes"] = _torch_model_shapes(shapes, args.shape_iters)
    return res


# -------------------------------------------------------------------------- parent
def _summary_rows(run: dict) -> list[tuple[str, str, float]]:
    rows = []
    if "error" in run:
        return [(run["flag_set"], f"error: {run['error'][:80]}", float("nan"))]
    fs = run["flag_set"]
    labelled = [(f"r{r['round']}", r) for r in run["jax"]["rounds"]]
    labelled += [("repeat", r) for r in run["jax_repeat"]["rounds"]]
    for tag, rnd in labelled:
        rows.append((fs, f"jax per_call {tag}", rnd["per_call"]["tflops_median"]))
        rows.append((fs, f"jax async_loop {tag}", rnd["async_loop"]["tflops"]))
        rows.append((fs, f"jax fori_loop {tag}", rnd["fori_loop"]["tflops"]))
        rows.append((fs, f"jax marginal {tag}", rnd["marginal"]["tflops"]))
    for i, t in enumerate(run["torch"]):
        rows.append((fs, f"torch events_loop #{i}", t["events_loop"]["tflops"]))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--size", type=int, default=8192, help="square matmul side")
    p.add_argument("--iters", type=int, default=50, help="calls per timing")
    p.add_argument("--shape-iters", type=int, default=200, help="calls per model-shape timing")
    p.add_argument(
        "--flag-sets", default="default,no_triton_gemm,autotune_0", help=f"of {list(FLAG_SETS)}"
    )
    p.add_argument("--model-shapes", default=MODEL_SHAPES, help="MxKxN list; '' for none")
    p.add_argument("--timeout", type=float, default=150.0, help="seconds per worker")
    p.add_argument("--out", default=None, help="JSON path")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--result", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args.worker:
        res = worker(args)
        Path(args.result).write_text(json.dumps(res))
        return 0

    record = {
        "name": "bench_matmul",
        "what": f"bf16 {args.size}^3 matmul, JAX vs PyTorch, per XLA flag set",
        **envinfo.environment(),
        "args": vars(args),
        "clocks_before": envinfo.clocks_text(),
        "runs": [],
    }
    base_flags = os.environ.get("XLA_FLAGS", "")
    for name in filter(None, args.flag_sets.split(",")):
        if name not in FLAG_SETS:
            raise SystemExit(f"--flag-sets: unknown {name!r}; choose from {list(FLAG_SETS)}")
        env = dict(os.environ, XLA_FLAGS=f"{base_flags} {FLAG_SETS[name]}".strip())
        result = Path(f"/tmp/bench_matmul_{os.getpid()}_{name}.json")
        cmd = [sys.executable, __file__, "--worker", name, "--result", str(result)]
        cmd += ["--size", str(args.size), "--iters", str(args.iters)]
        cmd += ["--shape-iters", str(args.shape_iters), "--model-shapes", args.model_shapes]
        t0 = time.time()
        try:
            proc = subprocess.run(
                cmd, env=env, capture_output=True, text=True, timeout=args.timeout
            )
            if proc.returncode == 0 and result.exists():
                run = json.loads(result.read_text())
            else:
                run = {"flag_set": name, "error": (proc.stderr or proc.stdout)[-2000:]}
        except subprocess.TimeoutExpired:
            run = {"flag_set": name, "error": f"worker timed out after {args.timeout} s"}
        run["wall_s"] = time.time() - t0
        record["runs"].append(run)
        rows = _summary_rows(run)
        for fs, method, tflops in rows:
            say(f"matmul {fs:15s} {method:24s} {tflops:9.2f} TFLOP/s", flush=True)
        record["clocks_after"] = envinfo.clocks_text()
        envinfo.write_record(args.out, record)  # after every worker: a timeout keeps these
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
