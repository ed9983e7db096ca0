"""A GAM policy (gam-small, random weights, 28 px) in the evaluator's compiled window against
the per-chunk path, on 2 MJX worlds; results to ``OUT/gam_window.json`` (own process: Warp
can hang the interpreter at exit).

    python tests/sim/_gam_window_worker.py OUT_DIR
"""

from __future__ import annotations

import json
import os
import sys
import traceback

# The tiny test policy lives in tests/policy: make the repository root importable.
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def main(out: str) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gam_jax.policy import Policy, PolicyConfig
    from gam_jax.sim import evaluator, policies, tasks
    from gam_jax.sim.env import BatchedEnv, EnvConfig, episode_keys
    from tests.policy import tiny

    N = 2
    cfg_m, params = tiny.config_and_params(chunk=4)
    pol = Policy(
        cfg_m, params, tiny.ACTION_STATS, tiny.PROPRIO_STATS,
        language_encoder=tiny.fake_t5, policy_config=PolicyConfig(num_envs=N),
    )  # fmt: skip
    gam = policies.GAMPolicy(pol)
    env = BatchedEnv(EnvConfig(image_size=tiny.S, depth=False), num_envs=N, render=True)
    task = jnp.full((N,), tasks.TASK_NAMES.index("lift_can"), jnp.int32)
    s0 = env.reset(
        episode_keys(0, np.arange(N)),
        task,
        jnp.full((N,), -1, jnp.int32),
        jnp.zeros((N,), jnp.int32),
    )
    instr = ["pick up the yellow can"] * N
    cfg = evaluator.EvalConfig(suite="lift_can", episodes=N, chunk=4, crop_area=0.9, window=3)
    view = evaluator._policy_view(env, cfg)

    gam.reset(instr)
    sh, acts = s0, []
    for _ in range(3):
        a = policies.check_actions(
            gam.act(view(s0 if not acts else sh)), N, np.ones(N, bool), instr
        )
        acts.append(a)
        sh, _ = env.run_chunk(sh, a)
    t_host = int(pol._state["t"])

    gam.reset(instr)
    sw, carry, bad = evaluator._window_fn(env, gam, cfg)(s0, gam.jax_params(), gam.jax_carry())
    first_jax, _ = jax.jit(gam.jax_step)(params, gam.jax_carry(), view(s0))

    qh, qw = np.asarray(sh.data.qpos), np.asarray(sw.data.qpos)
    res = {
        "t_host": t_host,
        "t_window": int(carry["t"]),
        "bad": np.asarray(bad).tolist(),
        "first_chunk_action_diff": float(np.abs(np.asarray(first_jax)[:, :4] - acts[0]).max()),
        "first_chunk_action_scale": float(np.abs(acts[0]).max()),
        "max_qpos_diff": float(np.abs(qw - qh).max()),
        "max_qpos_moved": float(np.abs(qh - np.asarray(s0.data.qpos)).max()),
        "steps": [np.asarray(sh.t).tolist(), np.asarray(sw.t).tolist()],
    }
    runs = {}
    for w in (0, 2):
        c = evaluator.EvalConfig(suite="lift_can", episodes=N, chunk=4, window=w, max_steps=12)
        r = evaluator.run(env, gam, c, progress=False)
        runs[str(w)] = {
            "success": r["success"].tolist(),
            "length": r["length"].tolist(),
            "phases": sorted(r["timing"]["phase_seconds"]),
        }
    res["runs"] = runs
    with open(os.path.join(out, "gam_window.json"), "w") as f:
        json.dump(res, f, indent=1)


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
