"""MJX-Warp runs for tests/sim/test_eval_loop.py, in their own process (Warp can hang the
interpreter at exit): tiny worlds (3 envs, 16 px), results to ``OUT/eval.json``.

    python tests/sim/_eval_worker.py OUT_DIR
"""

from __future__ import annotations

import json
import os
import sys
import traceback


def main(out: str) -> None:
    import jax.numpy as jnp
    import numpy as np

    from gam_jax.sim import evaluator, perturb, policies, protocol, report, tasks
    from gam_jax.sim.env import BatchedEnv, EnvConfig, episode_keys

    meta: dict = {}
    N, S = 3, 16
    env = BatchedEnv(EnvConfig(image_size=S, depth=False), num_envs=N, render=True)
    lift = tasks.TASK_NAMES.index("lift_can")
    task = jnp.full((N,), lift, jnp.int32)
    keys = episode_keys(0, np.arange(N))
    noise = perturb.AXES.index("noise")

    # Wait steps: the episode clock starts after them; how far objects move meanwhile.
    s0 = env.reset(keys, task, jnp.full((N,), -1, jnp.int32), jnp.zeros((N,), jnp.int32))
    s1 = env.settle(s0, steps=10)
    obj = np.asarray(env.privileged(s0).obj_pos), np.asarray(env.privileged(s1).obj_pos)
    meta["settle"] = {
        "t": np.asarray(s1.t).tolist(),
        "success": np.asarray(s1.success).tolist(),
        "done": np.asarray(s1.done).tolist(),
        "length": np.asarray(s1.length).tolist(),
        "max_object_shift_m": float(np.abs(obj[1] - obj[0]).max()),
        "q_cmd_change": float(np.abs(np.asarray(s1.q_cmd) - np.asarray(s0.q_cmd)).max()),
    }

    # Noise at level 0 is no noise: a batch with none at all (the cond's skip branch) and a
    # batch with a noisy world beside it, against the renderer's clean frames.
    for name, axis, level in (
        ("quiet", [-1, noise, noise], [0, 0, 0]),
        ("mixed", [-1, noise, noise], [0, 0, 5]),
    ):
        s = env.reset(keys, task, jnp.asarray(axis, jnp.int32), jnp.asarray(level, jnp.int32))
        seen = np.asarray(env.observe(s)["images"]).astype(int)
        clean = np.asarray(env.renderer.render(env.mx, s.data, s.vis)["images"]).astype(int)
        meta[f"noise_{name}"] = {
            "noise_std": np.asarray(s.vis.noise_std).tolist(),
            "max_abs_diff_per_world": np.abs(seen - clean).max(axis=(1, 2, 3, 4)).tolist(),
            "std_per_world": (seen - clean).std(axis=(1, 2, 3, 4)).tolist(),
        }

    # A deterministic closed-loop JAX policy of proprio: fingertips toward a point above
    # the table, gripper closing as they get near; chunk step k scales the motion (order
    # matters). (One that reads the frames differs by ~1e-3 in qpos after a chunk between
    # the two paths: docs/sim.md, "On-device loop".)
    def fn(obs):
        p = obs["proprio"]
        goal = jnp.asarray([0.55, 0.05, 0.95])
        d = jnp.tanh(8.0 * (goal - p[:, :3]))
        grip = jnp.where(jnp.linalg.norm(goal - p[:, :3], axis=-1) < 0.05, 1.0, -1.0)
        a = jnp.concatenate([d, jnp.zeros_like(d), grip[:, None]], -1)
        scale = jnp.linspace(1.0, 0.3, 8)[None, :, None]
        return a[:, None, :] * jnp.where(jnp.arange(7) < 3, scale, 1.0)

    # One compiled window of 3 chunks against 3 host-driven chunks from the same state.
    cfg = evaluator.EvalConfig(suite="lift_can", episodes=3, crop_area=0.9, window=3)
    pol = policies.JaxFunctionPolicy(fn)
    view = evaluator._policy_view(env, cfg)
    sw, _, bad = evaluator._window_fn(env, pol, cfg)(s1, None, None)
    sh = s1
    for _ in range(3):
        a = np.asarray(pol.act(view(sh)))
        sh, _ = env.run_chunk(sh, a)
    meta["window_vs_chunks"] = {
        "t": [np.asarray(sw.t).tolist(), np.asarray(sh.t).tolist()],
        "max_qpos_diff": float(np.abs(np.asarray(sw.data.qpos) - np.asarray(sh.data.qpos)).max()),
        "max_qpos_moved": float(np.abs(np.asarray(sh.data.qpos) - np.asarray(s1.data.qpos)).max()),
        "bad": np.asarray(bad).tolist(),
    }

    # Whole evaluations, per chunk and windowed (2 chunks a window, then a single chunk
    # to reach the 24-step cap), 2 batches each; rates and reports.
    runs = {}
    for label, window in (("per_chunk", 0), ("window", 2)):
        cfg = evaluator.EvalConfig(
            suite="lift_can", episodes=6, chunk=8, seed=3, wait_steps=4, crop_area=0.9,
            window=window, max_steps=24,
        )  # fmt: skip
        rep = report.evaluate(env, policies.JaxFunctionPolicy(fn), cfg, os.path.join(out, label),
                              progress=False)  # fmt: skip
        runs[label] = {
            "success": rep["success"],
            "lengths": [v["mean_length"] for v in rep["per_task"].values()],
            "rates": rep["rates"],
            "protocol": rep["protocol"],
            "lines": report.summary_lines(rep),
            "report_has": sorted(json.load(open(rep["files"]["report"]))),
        }
    meta["runs"] = runs

    # Device arrays reach a device_arrays policy; numpy reaches the others.
    seen_types = []

    def spy(obs):
        seen_types.append(type(obs["images"]).__name__)
        return np.asarray(fn({k: jnp.asarray(v) for k, v in obs.items() if k != "instruction"}))

    class Spy(policies.FunctionPolicy):
        device_arrays = True

    for label, pol in (("device", Spy(spy)), ("host", policies.FunctionPolicy(spy))):
        seen_types.clear()
        cfg = evaluator.EvalConfig(suite="lift_can", episodes=3, chunk=8, max_steps=8)
        evaluator.run(env, pol, cfg, progress=False)
        meta[f"types_{label}"] = sorted(set(seen_types))
    meta["policy_images_crop"] = protocol.crop_window(S, 0.9)
    with open(os.path.join(out, "eval.json"), "w") as f:
        json.dump(meta, f, indent=1, default=float)


if __name__ == "__main__":
    code = 0
    try:
        main(sys.argv[1])
    except Exception:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
