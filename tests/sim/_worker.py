"""Runs every MJX-Warp simulation the sim tests need, once, in its own process.

MJX-Warp can hang the interpreter at exit, so pytest never steps the simulator itself:
the session fixture in ``conftest.py`` runs this script (one compiled environment shared
by all checks), which saves results to ``<out>/results.npz`` and leaves with os._exit.

    python tests/sim/_worker.py OUT_DIR [--envs 20] [--size 32] [--episodes 2] [--robot R]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import traceback


def main(out: str, envs: int, size: int, episodes: int, robot: str) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx

    from gam_jax.sim import demos, evaluator, perturb, policies, tasks
    from gam_jax.sim.env import BatchedEnv, EnvConfig, SceneConfig, episode_keys

    res: dict[str, np.ndarray] = {}
    meta: dict = {"timings": {}}
    t0 = time.time()
    N = envs
    env = BatchedEnv(
        EnvConfig(scene=SceneConfig(robot=robot), image_size=size, depth=True),
        num_envs=N,
        render=True,
    )
    none = jnp.full((N,), -1, jnp.int32)
    zero = jnp.zeros((N,), jnp.int32)
    all_tasks = jnp.asarray(np.arange(N) % len(tasks.TASK_NAMES), jnp.int32)

    # 1. Scripted experts through the evaluator: success per task, episode lengths.
    cfg = evaluator.EvalConfig(suite="all", episodes=episodes, seed=0)
    r = evaluator.run(env, policies.ExpertPolicy(), cfg, progress=False)
    for k in ("task", "axis", "level", "success", "length", "failed"):
        res[f"expert_{k}"] = r[k]
    meta["expert_summary"] = evaluator.summarize(r)
    meta["timings"]["expert"] = time.time() - t0

    # 2. Determinism: the same keys give the same episode, bit for bit.
    keys = episode_keys(5, np.arange(N))
    acts = jax.random.uniform(jax.random.key(3), (N, 8, 7), minval=-0.5, maxval=0.5)
    runs = []
    for _ in range(2):
        s = env.reset(keys, all_tasks, none, zero)
        s, _ = env.run_chunk(s, acts)
        runs.append(np.asarray(s.data.qpos))
    res["det_a"], res["det_b"] = runs
    s_other = env.reset(episode_keys(6, np.arange(N)), all_tasks, none, zero)
    res["det_other_qpos0"] = np.asarray(s_other.data.qpos)
    res["det_qpos0"] = np.asarray(env.reset(keys, all_tasks, none, zero).data.qpos)
    res["chunk_t"] = np.asarray(s.t)

    # 2b. Execution noise of the experts (noise injection): at 0 it is the clean expert,
    # bit for bit; above 0 the executed path differs, the first label does not (the noise
    # acts on the execution only), and the same keys give the same noisy run.
    s0 = env.reset(keys, all_tasks, none, zero)
    m0 = env.expert_memory(s0)
    runs = {}
    for tag, kw in (
        ("default", {}),
        ("zero", {"action_noise": 0.0}),
        ("noisy", {"action_noise": 0.3}),
    ):
        for rep in ("a", "b"):
            s1, _, a1, _, _ = env.run_expert(s0, m0, steps=8, **kw)
            runs[f"{tag}_{rep}"] = (np.asarray(s1.data.qpos), np.asarray(a1))
    for k, (q, a) in runs.items():
        res[f"noise_{k}_qpos"], res[f"noise_{k}_actions"] = q, a

    # 3. Rendering conventions at the nominal start of every task.
    s = env.reset(keys, all_tasks, none, zero)
    obs = env.observe(s)
    for k, v in obs.items():
        res[f"obs_{k}"] = np.asarray(v)
    p = env.privileged(s)
    res["obs_obj_pos"] = np.asarray(p.obj_pos)

    # 4. Perturbations: every world the same episode (same key, task 0); world 0 is
    # nominal, then each axis at level 0 and at level 3.
    pairs = [(-1, 0)] + [(a, lv) for a in range(len(perturb.AXES)) for lv in (0, 3)]
    pairs += [(-1, 0)] * (N - len(pairs))
    axis = jnp.asarray([a for a, _ in pairs], jnp.int32)[:N]
    level = jnp.asarray([lv for _, lv in pairs], jnp.int32)[:N]
    same = episode_keys(7, np.zeros(N, np.int64))
    s = env.reset(same, jnp.zeros((N,), jnp.int32), axis, level)
    obs = env.observe(s)
    res["pert_axis"], res["pert_level"] = np.asarray(axis), np.asarray(level)
    res["pert_images"] = np.asarray(obs["images"])
    res["pert_extrinsics"] = np.asarray(obs["extrinsics"])
    res["pert_qpos"] = np.asarray(s.data.qpos)
    res["pert_mocap"] = np.asarray(s.data.mocap_pos)
    clean = env.renderer.render(env.mx, s.data, s.vis)["images"]
    res["pert_clean_images"] = np.asarray(clean)
    meta["pert_instructions"] = [
        perturb.instruction(tasks.TASK_NAMES[0], int(a), int(lv)) for a, lv in pairs[:N]
    ]

    # 5. An unstable world is failed and parked; the others carry on.
    s = env.reset(keys, all_tasks, none, zero)
    bad = s.data.qvel.at[3].set(jnp.nan)
    s = s._replace(data=s.data.replace(qvel=bad))
    s = env.step(s, jnp.zeros((N, 7)))
    res["nan_failed"], res["nan_done"] = np.asarray(s.failed), np.asarray(s.done)
    res["nan_qpos_finite"] = np.isfinite(np.asarray(s.data.qpos)).all(axis=1)
    s = env.step(s, jnp.zeros((N, 7)))
    res["nan_t"] = np.asarray(s.t)
    meta["buffers"] = env.buffer_use(s)

    # 5b. The arm link capsules collide in MJX-Warp: the joint targets of test_scene.py's
    # ARM_PUSH drive link 6 into the table (8-9 cm deep without the capsules).
    push = {0: -1.2, 1: 1.6, 3: -1.0, 5: 0.3}  # = tests/sim/test_scene.py ARM_PUSH
    sc, m = env.scene, env.scene.model
    s = env.reset(keys, all_tasks, none, zero)
    start = s.data.ctrl[:, sc.arm_ctrl]
    end = start
    for j, v in push.items():
        end = end.at[:, j].set(v)

    def push_run(d):
        def body(d, k):
            a = jnp.minimum(1.0, k / 300.0)
            d = d.replace(ctrl=d.ctrl.at[:, sc.arm_ctrl].set((1 - a) * start + a * end))
            return jax.vmap(lambda d: mjx.step(env.mx, d))(d), None

        d, _ = jax.lax.scan(body, d, jnp.arange(600, dtype=jnp.float32))
        return jax.vmap(lambda d: mjx.kinematics(env.mx, d))(d)

    d = jax.jit(push_run)(s.data)
    caps = [g for g in range(m.ngeom) if m.geom(g).name.startswith("link6_capsule")]
    gpos, gmat = np.asarray(d.geom_xpos)[:, caps], np.asarray(d.geom_xmat)[:, caps]
    gmat = gmat.reshape(N, len(caps), 3, 3)
    half, rad = m.geom_size[caps, 1], m.geom_size[caps, 0]
    tip_z = np.abs(gmat[..., 2, 2]) * half  # z reach of each segment's ends from its centre
    res["push_link6_low"] = (gpos[..., 2] - tip_z - rad).min(axis=1)
    res["push_hand_z"] = np.asarray(d.xpos)[:, m.body(sc.robot.hand_body).id, 2]
    meta["timings"]["checks"] = time.time() - t0

    # 6. Demonstrations through the RLDS writer (read back by the test process).
    from gam_jax.data.writer import RLDSWriter

    names = ("lift_can", "close_drawer")
    written = []
    with RLDSWriter(
        os.path.join(out, "rlds"), "gam_sim_test", image_size=size, progress=False
    ) as w:
        for ep, eid, ok in demos.rollouts(env, names, 1, seed=0, skip=w.has_episode):
            written.append([eid, bool(ok)])
            if ep is not None:
                w.add_episode(
                    ep.episode_id, ep.steps, language=ep.language, task=ep.task, source=ep.source
                )
                res[f"demo_{ep.task}_action"] = ep.steps["action"]
                res[f"demo_{ep.task}_proprio"] = ep.steps["proprio"]
    meta["demos"] = written
    meta["timings"]["demos"] = time.time() - t0

    # 7. The demonstrations' actions as a policy would hand them over (the dataset's
    # units: metres / radians, gripper 1 = close / 0 = open, as the data registry maps
    # the written +1 / -1), C per call, through the evaluator's chunk execution from the
    # same scenes: the demonstrations' successes and lengths must come back.
    C = 8
    chunks = {t: res[f"demo_{t}_action"].copy() for t in names if f"demo_{t}_action" in res}
    for a in chunks.values():
        a[:, 6] = np.clip(a[:, 6], 0.0, 1.0)
    calls = [0]

    def replay(obs):
        k, out = calls[0], np.zeros((N, C, 7), np.float32)
        calls[0] += 1
        for j in range(N):  # the spare worlds replay the last episode, as the plan pads
            a = chunks[names[min(j, len(names) - 1)]]
            out[j] = a[np.minimum(np.arange(k * C, k * C + C), len(a) - 1)]
        return out

    cfg = evaluator.EvalConfig(suite=",".join(names), episodes=1, seed=0, chunk=C)
    pol = policies.FunctionPolicy(replay, units="physical", control=env.config.control)
    r = evaluator.run(env, pol, cfg, progress=False)
    res["replay_success"], res["replay_length"] = r["success"], r["length"]
    meta["timings"]["total"] = time.time() - t0
    np.savez_compressed(os.path.join(out, "results.npz"), **res)
    with open(os.path.join(out, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1, default=float)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--envs", type=int, default=20)
    ap.add_argument("--size", type=int, default=32)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--robot", default="robosuite")
    a = ap.parse_args()
    code = 0
    try:
        main(a.out, a.envs, a.size, a.episodes, a.robot)
    except Exception:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
