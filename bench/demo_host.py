"""The host's share of writing demonstrations: the numpy work of ``gam_jax.sim.demos``'s loop
per chunk of control steps, and the writer per episode, on synthetic chunks (no simulator).

On the GPU the loop is host-bound (400 demonstrations in 116 s at 5-9 control steps/s on an
H200, where the evaluation steps and renders the same worlds at ~40/s), so these numbers say
what a chunk costs besides the simulation:

    python -m bench.demo_host --num-envs 200 --size 96 [--out demo_host.json]

``depth_to_mm`` is timed beside the plain definition it replaced (float64 ``where`` of
``where``, 1.7-2x slower in a steady loop), ``copies`` is the per-world split of a chunk, ``write_episode`` one
``SimRecordWriter.add_episode`` of a 120-step episode with its shard commit.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np


def definition_mm(depth: np.ndarray) -> np.ndarray:
    """The depth conversion as written down (``writer.depth_to_mm``'s contract)."""
    m = depth.astype(np.float64) * 1000.0
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(m) & (m > 0) & (m < 65534.5)
    return np.where(ok, np.rint(np.where(ok, m, 0.0)), 0).astype(np.uint16)


def _best(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def measure(num_envs: int, size: int, chunk: int = 8, steps: int = 120, repeat: int = 3) -> dict:
    from gam_jax.data.sim_records import SimRecordWriter
    from gam_jax.data.writer import depth_to_mm
    from gam_jax.sim import demos
    from gam_jax.sim.controller import ControlConfig

    rng = np.random.default_rng(0)
    n, s, c = num_envs, size, chunk
    obs = {
        "images": rng.integers(0, 255, (c, n, 2, s, s, 3), dtype=np.uint8),
        "depth": rng.uniform(0.3, 2.0, (c, n, 2, s, s)).astype(np.float32),
        "proprio": rng.normal(size=(c, n, 7)).astype(np.float32),
        "intrinsics": np.tile(np.eye(3, dtype=np.float32), (c, n, 2, 1, 1)),
        "extrinsics": np.tile(np.eye(4, dtype=np.float32), (c, n, 2, 1, 1)),
        "action": rng.normal(size=(c, n, 7)).astype(np.float32),
    }

    def copies():  # what the loop does for every world still running
        bufs: dict[int, dict] = {j: {} for j in range(n)}
        for j in bufs:
            for k, v in obs.items():
                bufs[j].setdefault(k, []).append(v[:, j].copy())

    out = {
        "num_envs": n,
        "size": s,
        "chunk": c,
        "depth_to_mm_ms": 1e3 * _best(lambda: depth_to_mm(obs["depth"]), repeat),
        "depth_definition_ms": 1e3 * _best(lambda: definition_mm(obs["depth"]), repeat),
        "copies_ms": 1e3 * _best(copies, repeat),
    }
    one = {k: np.concatenate([v[:, 0]] * -(-steps // c), 0)[:steps] for k, v in obs.items()}
    one["depth"] = depth_to_mm(one["depth"])
    ep = demos._episode_steps(one, steps, ControlConfig())
    with tempfile.TemporaryDirectory() as d:
        with SimRecordWriter(d, "gam_sim", image_size=s, episodes_per_shard=1) as w:
            times = []
            for e in range(max(repeat, 3)):
                t0 = time.perf_counter()
                w.add_episode(f"episode_{e}", ep, language="lift the can", task="lift_can")
                times.append(time.perf_counter() - t0)
    out["write_episode_ms"] = 1e3 * min(times)
    out["episode_steps"] = steps
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=200)
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--out", help="JSON file to write")
    args = ap.parse_args(argv)
    rec = measure(args.num_envs, args.size)
    from bench import envinfo

    rec.update(envinfo.environment(()))
    print(
        json.dumps(
            {
                k: (round(v, 1) if isinstance(v, float) else v)
                for k, v in rec.items()
                if not isinstance(v, dict)
            },
            indent=1,
        )
    )
    if args.out:
        envinfo.write_record(args.out, rec)
    return rec


if __name__ == "__main__":
    main()
