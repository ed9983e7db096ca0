"""Simulator throughput: environment steps per second with both cameras rendered.

    python bench/sim.py --num-envs 16 64 256 1024            # MJX-Warp (GPU/CPU)
    python bench/sim.py --backend mujoco --num-envs 1        # one env, MuJoCo C + GL

``mjx``: N worlds in one jitted loop of control steps (10 physics sub-steps of 5 ms,
differential IK, gripper) with the external and wrist cameras rendered at
``image_size`` every control step by MJX's Warp ray tracer; also physics alone. Rendered
pixels are reduced into a checksum so nothing is optimised away.

``grasp``: grasp stability (CPU is fine): the expert lifts the can in every world, then
the hand shakes it for ``steps`` control steps along a sinusoid of 2-12 cm amplitude per
axis and period 0.4 s (gripper closed); reports per amplitude how many worlds still hold
the can and how far it slipped in the hand. Run it for both robots to compare them.

``mujoco``: the LIBERO setting (robosuite's): one environment in one process, MuJoCo C
physics (same scene, same sub-steps) and MuJoCo's OpenGL renderer (``MUJOCO_GL``, EGL by
default) for both cameras. It leaves out robosuite's Python controller overhead, so it
bounds LIBERO's single-process speed from above.

Results (with card, versions, date, load average) go to ``--out`` as JSON.
"""

from __future__ import annotations

import dataclasses
import os
import time


@dataclasses.dataclass(frozen=True)
class Args:
    """Benchmark settings.

    backend: ``mjx`` (batched, Warp), ``grasp`` (grasp stability) or ``mujoco`` (single
      env, C physics + OpenGL).
    num_envs: batch sizes to time.
    steps: timed control steps per batch size (after one warm-up call).
    image_size: camera resolution.
    depth: also render depth.
    physics: also time physics without rendering.
    render_only: also time rendering without physics (both cameras of an unchanging
      scene: issue 20's "rendering alone" figure).
    robot: ``robosuite`` or ``menagerie``.
    out: JSON path (default bench/results/sim_<backend>_<device>.json).
    """

    backend: str = "mjx"
    num_envs: tuple[int, ...] = (16, 64, 256, 1024)
    steps: int = 32
    image_size: int = 224
    depth: bool = False
    physics: bool = True
    render_only: bool = True
    robot: str = "robosuite"
    out: str | None = None
    chunk: int = 8


def _device_tag() -> str:
    import jax

    d = jax.devices()[0]
    kind = getattr(d, "device_kind", d.platform).lower().replace(" ", "_")
    return "".join(c for c in kind if c.isalnum() or c in "_-")


def bench_mjx(args: Args, save) -> list[dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from gam_jax.sim import tasks
    from gam_jax.sim.env import BatchedEnv, EnvConfig, SceneConfig, episode_keys

    rows = []
    for n in args.num_envs:
        cfg = EnvConfig(
            scene=SceneConfig(robot=args.robot), image_size=args.image_size, depth=args.depth
        )
        t_build = time.time()
        env = BatchedEnv(cfg, num_envs=n, render=True)
        task = jnp.asarray(np.arange(n) % len(tasks.TASK_NAMES), jnp.int32)
        none = jnp.full((n,), -1, jnp.int32)
        s0 = env.reset(episode_keys(0, np.arange(n)), task, none, jnp.zeros(n, jnp.int32))
        key = jax.random.key(1)

        def loop(env, s, key, mode: str):
            render = mode != "physics"

            def body(carry, k):
                s, acc = carry
                if mode == "render_only":
                    # The barrier makes the carried state look new to XLA every iteration,
                    # so the render (an FFI call on a loop-invariant input) is not hoisted
                    # out of the scan and run once.
                    s = jax.lax.optimization_barrier(s)
                else:
                    a = jax.random.uniform(k, (n, 7), minval=-0.3, maxval=0.3)
                    s = env._step(s, a)
                if render:
                    obs = env._observe(s)
                    acc = acc + jnp.mean(obs["images"][:, :, ::16, ::16].astype(jnp.float32))
                return (s, acc), None

            keys = jax.random.split(key, args.chunk)
            (s, acc), _ = jax.lax.scan(body, (s, jnp.zeros(())), keys)
            return s, acc

        row = {"num_envs": n, "image_size": args.image_size, "depth": args.depth}
        modes = ["render"] + ["physics"] * args.physics + ["render_only"] * args.render_only
        for mode in modes:
            fn = jax.jit(lambda s, k, m=mode, e=env: loop(e, s, k, m))
            t0 = time.time()
            s, acc = fn(s0, key)
            jax.block_until_ready(acc)
            row[f"{mode}_first_call_s"] = time.time() - t0
            calls = max(1, args.steps // args.chunk)
            t0 = time.time()
            for i in range(calls):
                s, acc = fn(s, jax.random.fold_in(key, i))
            jax.block_until_ready(acc)
            dt = time.time() - t0
            sps = n * calls * args.chunk / dt
            row[f"{mode}_env_steps_per_s"] = sps
            if mode == "render":
                row["frames_per_s"] = 2 * sps
            if mode == "render_only":
                row["render_only_frames_per_s"] = 2 * sps
            print(
                f"N={n:5d} {mode:11s} {sps:10.1f} env-steps/s"
                + (f"  {2 * sps:10.1f} frames/s" if mode != "physics" else ""),
                flush=True,
            )
            save(rows + [row])  # every mode: a size cut short keeps what it timed
        row["build_s"] = time.time() - t_build
        row["buffers"] = env.buffer_use(s)
        rows.append(row)
        save(rows)  # after every size: a later size running out of time loses nothing
    return rows


SHAKE_AMPLITUDES = (0.02, 0.05, 0.08, 0.12)  # metres
SHAKE_PERIOD = 8  # control steps (0.4 s at 20 Hz)
SHAKE_YAW = 0.3  # radians of wrist turn per 3 cm of shake amplitude


def bench_grasp(args: Args, save) -> list[dict]:
    import jax.numpy as jnp
    import numpy as np

    from gam_jax.sim import tasks
    from gam_jax.sim.env import BatchedEnv, EnvConfig, SceneConfig, episode_keys
    from gam_jax.sim.tasks import CAN

    rows = []
    for n in args.num_envs:
        env = BatchedEnv(EnvConfig(scene=SceneConfig(robot=args.robot)), num_envs=n, render=False)
        task = jnp.full((n,), tasks.TASK_NAMES.index("lift_can"), jnp.int32)
        s = env.reset(
            episode_keys(0, np.arange(n)),
            task,
            jnp.full((n,), -1, jnp.int32),
            jnp.zeros((n,), jnp.int32),
        )
        mem = env.expert_memory(s)
        for _ in range(0, tasks.TASKS["lift_can"].max_steps, args.chunk):
            s, mem, _, _, _ = env.run_expert(s, mem, steps=args.chunk)
            if np.asarray(s.done).all():
                break
        lifted = np.asarray(s.success)

        def rel(s):
            p = env.privileged(s)
            R = np.asarray(p.eef_mat)
            d = np.asarray(p.obj_pos[:, CAN] - p.eef_pos)
            return np.einsum("nji,nj->ni", R, d)  # can position in the hand frame

        # Shake under a task that stays unsolved (the drawer stays shut), so the episode
        # does not end and freeze the hand.
        s = s._replace(
            done=jnp.zeros_like(s.done),
            success=jnp.zeros_like(s.success),
            t=jnp.zeros_like(s.t),
            task=jnp.full_like(s.task, tasks.TASK_NAMES.index("open_drawer")),
        )
        still = jnp.zeros((n, args.chunk, 7)).at[..., 6].set(1.0)
        s, _ = env.run_chunk(s, still)  # settle in the hand before measuring
        before = rel(s)
        # A bounded shake: the hand follows offsets A sin(w t + phase) on every axis
        # (random phases), period SHAKE_PERIOD steps; world i gets amplitude amps[i % 4].
        amps = np.asarray(SHAKE_AMPLITUDES)[np.arange(n) % len(SHAKE_AMPLITUDES)]
        phase = np.random.default_rng(0).uniform(0, 2 * np.pi, (n, 4))
        T = max(1, args.steps // args.chunk) * args.chunk
        w = 2 * np.pi / SHAKE_PERIOD
        t = np.arange(T + 1)[:, None, None]
        off = amps[None, :, None] * np.sin(w * t + phase[None])  # (T + 1, n, 4)
        vel = np.diff(off, axis=0)  # per-step displacement
        cfg = env.config.control
        acts = np.zeros((T, n, 7), np.float32)
        acts[..., :3] = vel[..., :3] / cfg.pos_scale
        acts[..., 5] = vel[..., 3] * (SHAKE_YAW / 0.03) / cfg.rot_scale  # 0.3 rad at 3 cm
        acts[..., 6] = 1.0
        t0 = time.time()
        for i in range(0, T, args.chunk):
            s, _ = env.run_chunk(s, jnp.asarray(np.swapaxes(acts[i : i + args.chunk], 0, 1)))
            d = np.linalg.norm(rel(s), axis=-1)
            print(f"  shake step {i + args.chunk}: held {np.mean(d < 0.04):.2f}", flush=True)
        s, _ = env.run_chunk(s, still)
        after = rel(s)
        held = np.linalg.norm(after, axis=-1) < 0.04
        slip = np.linalg.norm(after - before, axis=-1)
        per_amp = {}
        for a in SHAKE_AMPLITUDES:
            m = lifted & (amps == a)
            per_amp[f"{100 * a:.0f}cm"] = {
                "held": float(held[m].mean()) if m.any() else None,
                "slip_mm_median": float(1000 * np.median(slip[m & held]))
                if (m & held).any()
                else None,
            }
        row = {
            "num_envs": n,
            "robot": args.robot,
            "shake_steps": T,
            "shake_period_s": SHAKE_PERIOD / cfg.control_hz,
            "lifted": float(lifted.mean()),
            "by_amplitude": per_amp,
            "shake_env_steps_per_s": n * T / (time.time() - t0),
        }
        print(row, flush=True)
        rows.append(row)
        save(rows)
    return rows


def bench_mujoco(args: Args, save) -> list[dict]:
    import mujoco
    import numpy as np

    from gam_jax.sim import scene
    from gam_jax.sim.env import EnvConfig

    cfg = EnvConfig(scene=scene.SceneConfig(robot=args.robot))
    sc = scene.build(cfg.scene)
    m = sc.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    S = args.image_size
    r = mujoco.Renderer(m, S, S)
    rng = np.random.default_rng(0)
    rows = []
    for mode in ("render", "physics"):
        steps = 0
        t0 = time.time()
        while steps < args.steps * 4:
            d.ctrl[sc.arm_ctrl] = d.qpos[sc.arm_qpos] + rng.uniform(-0.01, 0.01, 7)
            for _ in range(cfg.control.substeps):
                mujoco.mj_step(m, d)
            if mode == "render":
                for cam in ("external", "wrist"):
                    r.update_scene(d, camera=cam)
                    r.render()
            steps += 1
        dt = time.time() - t0
        rows.append(
            {
                "num_envs": 1,
                "mode": mode,
                "env_steps_per_s": steps / dt,
                "frames_per_s": 2 * steps / dt if mode == "render" else None,
                "image_size": S,
                "gl": os.environ.get("MUJOCO_GL"),
            }
        )
        print(f"mujoco {mode:8s} {steps / dt:8.1f} env-steps/s", flush=True)
        save(rows)
    return rows


def main(args: Args) -> int:
    from gam_jax.sim.evaluator import environment_info, write_json

    benches = {"mjx": bench_mjx, "grasp": bench_grasp, "mujoco": bench_mujoco}
    if args.backend not in benches:
        raise ValueError(f"--backend must be one of {list(benches)}, got {args.backend!r}")
    info = environment_info()
    out = args.out or f"bench/results/sim_{args.backend}_{args.robot}_{_device_tag()}.json"
    card = info["device"] if info["platform"] != "cpu" else f"CPU ({os.cpu_count()} cores)"

    def save(rows):
        write_json(
            out,
            {
                "name": "bench_sim",
                "backend": args.backend,
                "card": card,
                "robot": args.robot,
                "args": dataclasses.asdict(args),
                "results": rows,
                **info,
                "loadavg_after": list(os.getloadavg()),
            },
        )

    benches[args.backend](args, save)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    from gam_jax.sim import cli  # gam_jax.sim defaults MUJOCO_GL to egl before mujoco loads

    cli.run(main, Args)
