"""How often MJX-Warp's constraint solver runs out of line-search iterations, and whether it matters.

    python bench/sim_linesearch.py --num-envs 16 --steps 60 --ls 20 50 --out bench/results/sim_linesearch_cpu.json

Every world reports it through the sticky per-world bitmask ``data._impl.overflow`` (bit
``LS_ITERATIONS``; the console line "linesearch iterations limit reached" is printed from the
same kernel branch). For each ``ls_iterations`` setting the same worlds (one of every task,
round robin) run the same uniform random actions in [-1, 1] (physics only, no rendering), then
the scripted experts to the end of their episodes. Outcomes are compared across settings:
success, unstable worlds, and how far the objects ended up from the first setting's positions.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def run(num_envs: int, steps: int, ls: int, seed: int):
    import jax.numpy as jnp
    import numpy as np
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

    from gam_jax.sim import tasks
    from gam_jax.sim.env import BatchedEnv, EnvConfig, SceneConfig, episode_keys

    t0 = time.time()
    env = BatchedEnv(
        EnvConfig(scene=SceneConfig(ls_iterations=ls)), num_envs=num_envs, render=False
    )
    N = num_envs
    task = jnp.asarray(np.arange(N) % len(tasks.TASK_NAMES), jnp.int32)
    none, zero = jnp.full((N,), -1, jnp.int32), jnp.zeros((N,), jnp.int32)
    keys = episode_keys(seed, np.arange(N))
    bits = lambda s: np.asarray(s.data._impl.overflow).reshape(N)  # noqa: E731
    out = {"ls_iterations": ls, "build_s": time.time() - t0}

    # Random actions: the same draws for every setting.
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1, 1, (N, steps, 7)).astype(np.float32)
    s = env.reset(keys, task, none, zero)
    t1 = time.time()
    s, _ = env.run_chunk(s, jnp.asarray(acts))
    b = bits(s)
    out["random"] = {
        "ls_worlds": int(((b & int(OverflowType.LS_ITERATIONS)) != 0).sum()),
        "iter_worlds": int(((b & int(OverflowType.ITERATIONS)) != 0).sum()),
        "unstable": int(np.asarray(s.failed).sum()),
        "success": int(np.asarray(s.success).sum()),
        "ls_mask": ((b & int(OverflowType.LS_ITERATIONS)) != 0).tolist(),
        "qpos": np.asarray(s.data.qpos).tolist(),
        "seconds": time.time() - t1,
    }

    # Scripted experts to the step limit (or success) of every world.
    s = env.reset(keys, task, none, zero)
    mem = env.expert_memory(s)
    t1 = time.time()
    limit = int(tasks.max_steps_table()[np.asarray(task)].max())
    done = 0
    while done < limit and not np.asarray(s.done).all():
        s, mem, _, _, _ = env.run_expert(s, mem, steps=16)
        done += 16
    b = bits(s)
    out["expert"] = {
        "ls_worlds": int(((b & int(OverflowType.LS_ITERATIONS)) != 0).sum()),
        "iter_worlds": int(((b & int(OverflowType.ITERATIONS)) != 0).sum()),
        "unstable": int(np.asarray(s.failed).sum()),
        "success": int(np.asarray(s.success).sum()),
        "success_mask": np.asarray(s.success).tolist(),
        "length": np.asarray(s.length).tolist(),
        "seconds": time.time() - t1,
    }
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--ls", type=int, nargs="+", default=[20, 50])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="bench/results/sim_linesearch_cpu.json")
    a = p.parse_args()
    import numpy as np

    from gam_jax.sim import evaluator

    runs = [run(a.num_envs, a.steps, ls, a.seed) for ls in a.ls]
    base = np.asarray(runs[0]["random"]["qpos"])
    for r in runs:
        q = np.asarray(r["random"].pop("qpos"))
        r["random"]["max_qpos_diff_vs_first"] = float(np.abs(q - base).max())
        r["random"]["worlds_qpos_diff_gt_1cm"] = int((np.abs(q - base).max(-1) > 0.01).sum())
        print(json.dumps({k: v for k, v in r.items()}, default=str))
    res = {
        "num_envs": a.num_envs,
        "random_steps": a.steps,
        "seed": a.seed,
        "runs": runs,
        **evaluator.environment_info(),
    }
    evaluator.write_json(a.out, res)
    print("wrote", a.out)


if __name__ == "__main__":
    main()
    os._exit(0)  # MJX-Warp can hang the interpreter at exit
