"""The host's cost of one jitted call against the number of array arguments it takes.

    python bench/dispatch.py --out dispatch.json [--leaves 1,100,500,1006,2000]

GAM-Giant's policy step takes its params as 1,006 arrays. At batch 1 on an H100 the blocking
step took 12.7 ms and back-to-back steps 6.5 ms (bench/NOTES.md, "Version 2: outcome"): about
6 ms of host work per call that pipelining hides. This measures the part of it that does not
depend on the program: a jitted function that reads one element of each of N small arrays
(so none is pruned) and does nothing else, called blocking (call + wait) and back to back
(``--calls`` calls, then one wait), on the default backend. If the per-call cost at 1,006
arrays is a large share of the 6 ms, packing the params into fewer arrays is the lever;
if it is small, the cost is in the program's kernel launches (command buffers).

The JSON (rewritten after each N): per N the median and p90 of blocking calls, the mean of
pipelined calls, and the device.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from bench.stages import say  # noqa: E402
from bench.timing import stats_ms  # noqa: E402
from gam_jax.utils.files import write_text_atomic  # noqa: E402


def measure(n: int, calls: int) -> dict:
    """Blocking and pipelined seconds per call of a jit over ``n`` (4,) float32 arrays."""
    import jax
    import jax.numpy as jnp

    leaves = [jnp.full((4,), float(i), jnp.float32) for i in range(n)]
    f = jax.jit(lambda xs: sum(x[0] for x in xs))
    t0 = time.perf_counter()
    f(leaves).block_until_ready()
    compile_s = time.perf_counter() - t0
    for _ in range(10):
        f(leaves).block_until_ready()
    blocking = []
    for _ in range(calls):
        t0 = time.perf_counter()
        f(leaves).block_until_ready()
        blocking.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    outs = [f(leaves) for _ in range(calls)]
    jax.block_until_ready(outs)
    pipelined = (time.perf_counter() - t0) / calls
    value = float(outs[-1])
    if value != n * (n - 1) / 2:
        raise RuntimeError(f"dispatch benchmark: wrong sum {value} for {n} arrays")
    return {
        "arrays": n,
        "compile_s": round(compile_s, 3),
        # blocking_n, blocking_median_ms, blocking_p90_ms, ... (bench.timing.stats_ms)
        **{f"blocking_{k}": v for k, v in stats_ms(blocking).items()},
        "pipelined_mean_ms": pipelined * 1e3,
        "calls": calls,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--leaves", default="1,100,500,1006,2000", help="array counts, comma-separated")
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    import jax

    dev = jax.devices()[0]
    record = {
        "name": "jit_dispatch_by_argument_count",
        "device": getattr(dev, "device_kind", str(dev)),
        "platform": dev.platform,
        "jax": jax.__version__,
        "what": "a jit reading one element of each of N (4,) float32 arrays: the host's cost "
        "of a call by argument count (GAM-Giant's params are 1,006 arrays)",
        "points": [],
    }
    for n in (int(v) for v in args.leaves.split(",") if v.strip()):
        p = measure(n, args.calls)
        record["points"].append(p)
        write_text_atomic(args.out, json.dumps(record, indent=1) + "\n")
        say(
            f"dispatch: {n} arrays: blocking {p['blocking_median_ms']:.3f} ms "
            f"(p90 {p['blocking_p90_ms']:.3f}), pipelined {p['pipelined_mean_ms']:.3f} ms a call"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
