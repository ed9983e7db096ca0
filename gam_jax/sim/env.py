"""The batched environment: N worlds of one scene stepped and rendered inside ``jit``.

:class:`BatchedEnv` compiles the scene once, puts it on the device with
``impl="warp"`` and builds jitted functions that close over the model (passing it as an
argument costs ~40x per call). Physics loops are ``scan`` of ``vmap`` (the Warp
render context has a fixed world count). One control step is ``substeps`` physics
steps with joint targets interpolated from the previous command, then kinematics, so
the state read by predicates, proprio and cameras is that of the end of the step.

A world that goes unstable (non-finite or runaway state) is marked failed and done and
parked at the home configuration; the other worlds are unaffected.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from gam_jax.sim import controller, experts, perturb, scene, state, tasks
from gam_jax.sim.controller import ControlConfig
from gam_jax.sim.render import Renderer
from gam_jax.sim.scene import SceneConfig
from gam_jax.utils import console

MAX_QVEL = 100.0  # rad/s or m/s: beyond this a world is considered unstable


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Simulator settings.

    image_size: rendered image side (224 for policies and datasets; tests use less).
    depth: also render depth.
    contacts_per_world, constraints_per_world: MJX-Warp buffer sizes (``naconmax`` is
      ``contacts_per_world * N`` shared by all worlds, ``njmax`` per world).
    """

    scene: SceneConfig = SceneConfig()
    control: ControlConfig = ControlConfig()
    image_size: int = 224
    depth: bool = True
    contacts_per_world: int = 64
    constraints_per_world: int = 400

    def __post_init__(self):
        period = self.control.substeps * self.scene.timestep
        if abs(period * self.control.control_hz - 1.0) > 1e-6:
            raise ValueError(
                f"EnvConfig: control.substeps * scene.timestep = {period:.4f} s must equal "
                f"1 / control.control_hz = {1 / self.control.control_hz:.4f} s"
            )
        if self.image_size < 8:
            raise ValueError(f"EnvConfig.image_size must be >= 8, got {self.image_size}")
        for f in ("contacts_per_world", "constraints_per_world"):
            if getattr(self, f) < 1:
                raise ValueError(f"EnvConfig.{f} must be >= 1, got {getattr(self, f)}")


class EnvState(NamedTuple):
    """Batched episode state (leading axis N on every field).

    data: ``mjx.Data``; q_cmd (N, 7) joint command; closed (N,) gripper command;
    t (N,) control steps taken; task (N,) task index; axis, level (N,) perturbation;
    success, done, failed (N,) bool (latched); length (N,) steps at done (0 before);
    key (N,) PRNG keys; vis: per-world :class:`~gam_jax.sim.perturb.Visual`.
    """

    data: mjx.Data
    q_cmd: jnp.ndarray
    closed: jnp.ndarray
    t: jnp.ndarray
    task: jnp.ndarray
    axis: jnp.ndarray
    level: jnp.ndarray
    success: jnp.ndarray
    done: jnp.ndarray
    failed: jnp.ndarray
    length: jnp.ndarray
    key: jax.Array
    vis: perturb.Visual


class BatchedEnv:
    """``num_envs`` worlds of the tabletop scene.

    Args:
      config: simulator settings.
      num_envs: batch size N (fixed: it sizes the contact buffer and render context).
      render: create the N-world renderer (needed by :meth:`observe`).
      video_envs, video_size: also create a small renderer for the first ``video_envs``
        worlds, used to record rollout videos every control step.
    """

    def __init__(
        self,
        config: EnvConfig | None = None,
        num_envs: int = 16,
        render: bool = True,
        video_envs: int = 0,
        video_size: int = 128,
    ):
        self.config = config = config or EnvConfig()
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = N = int(num_envs)
        self.scene = sc = scene.build(config.scene)
        m = sc.model
        console.init_warp()  # before Warp's first use: its start-up lines follow --verbose
        self.mx = console.sim_overflow_warnings(mjx.put_model(m, impl="warp"))
        self._d0 = mjx.make_data(
            m,
            impl="warp",
            naconmax=config.contacts_per_world * N,
            njmax=config.constraints_per_world,
        )
        self.ix = state.Indices.of(sc)
        self.nominal = perturb.Nominal.of(sc)
        self.renderer = Renderer(sc, N, config.image_size, config.depth) if render else None
        self.video_envs = min(int(video_envs), N)
        self.video_renderer = (
            Renderer(sc, self.video_envs, video_size, depth=False) if self.video_envs else None
        )
        self._home = jnp.asarray(sc.home_qpos)
        self._home_ctrl = jnp.asarray(sc.home_ctrl)
        self._q_low = jnp.asarray(m.jnt_range[sc.arm_joint_ids, 0])
        self._q_high = jnp.asarray(m.jnt_range[sc.arm_joint_ids, 1])
        self._max_steps = jnp.asarray(tasks.max_steps_table())
        self._grip_open = jnp.asarray(sc.robot.gripper_ctrl_open, jnp.float32)
        self._grip_close = jnp.asarray(sc.robot.gripper_ctrl_close, jnp.float32)
        self.reset = jax.jit(self._reset)
        self.step = jax.jit(self._step)
        self.run_chunk = jax.jit(self._run_chunk, static_argnames=("record_video",))
        self.run_expert = jax.jit(
            self._run_expert,
            static_argnames=("steps", "record", "record_video", "noise_hold"),
        )
        self.settle = jax.jit(self._settle, static_argnames=("steps",))
        self.observe = jax.jit(self._observe)
        self.privileged = jax.jit(self._privileged)

    # ---- reset -------------------------------------------------------------------------

    def _reset(
        self, keys: jax.Array, task: jnp.ndarray, axis: jnp.ndarray, level: jnp.ndarray
    ) -> EnvState:
        """New episodes in every world.

        Args:
          keys: (N,) PRNG keys (one per episode: results depend only on it, the task and
            the perturbation, not on the batch it runs in).
          task: (N,) int32 task indices; axis, level: (N,) int32 perturbation per world
            (axis -1 = none).
        """
        sc, ix, d0 = self.scene, self.ix, self._d0

        def one(key, task, axis, level):
            k_lay, k_arm, k_vis, k_ep = jax.random.split(key, 4)
            obj_pos, obj_quat, fix_pos, fix_quat, drawer = tasks.sample_layout(
                k_lay, task, perturb.layout_level(axis, level)
            )
            qpos = self._home
            for i, adr in enumerate(sc.object_qpos):
                qpos = qpos.at[adr : adr + 3].set(obj_pos[i]).at[adr + 3 : adr + 7].set(obj_quat[i])
            qpos = qpos.at[sc.drawer_qpos].set(drawer)
            std = perturb.robot_init_std(axis, level)
            arm = self._home[sc.arm_qpos] + std * jax.random.normal(k_arm, (7,))
            arm = jnp.clip(arm, self._q_low, self._q_high)
            qpos = qpos.at[sc.arm_qpos].set(arm)
            ctrl = self._home_ctrl.at[sc.arm_ctrl].set(arm)
            mocap_pos = d0.mocap_pos.at[ix.fixture_mocap].set(fix_pos)
            mocap_quat = d0.mocap_quat.at[ix.fixture_mocap].set(fix_quat)
            d = d0.replace(
                qpos=qpos,
                qvel=jnp.zeros_like(d0.qvel),
                ctrl=ctrl,
                mocap_pos=mocap_pos,
                mocap_quat=mocap_quat,
            )
            vis = perturb.visual(self.nominal, k_vis, axis, level)
            return d, arm, vis, k_ep

        d, arm, vis, k_ep = jax.vmap(one)(keys, task, axis, level)
        d = jax.vmap(lambda d: mjx.forward(self.mx, d))(d)
        N = self.num_envs
        zeros_b = jnp.zeros((N,), bool)
        return EnvState(
            data=d,
            q_cmd=arm,
            closed=zeros_b,
            t=jnp.zeros((N,), jnp.int32),
            task=task.astype(jnp.int32),
            axis=axis.astype(jnp.int32),
            level=level.astype(jnp.int32),
            success=zeros_b,
            done=zeros_b,
            failed=zeros_b,
            length=jnp.zeros((N,), jnp.int32),
            key=k_ep,
            vis=vis,
        )

    # ---- stepping ----------------------------------------------------------------------

    def _step(self, s: EnvState, action: jnp.ndarray) -> EnvState:
        """One control step of every world with ``action`` (N, 7). Done worlds hold
        still: no motion, and the gripper keeps its last command."""
        cfg = self.config.control
        sc, ix = self.scene, self.ix
        action = _hold_if_done(s, jnp.nan_to_num(action))
        d = s.data

        def command(d, a, q_cmd):
            q = d.qpos[sc.arm_qpos]
            return controller.ik_step(
                cfg,
                a,
                q,
                q_cmd,
                self._home[sc.arm_qpos],
                self._q_low,
                self._q_high,
                d.xanchor[ix.arm_joint],
                d.xaxis[ix.arm_joint],
                d.site_xpos[ix.eef_site],
            )

        q_new = jax.vmap(command)(d, action, s.q_cmd)
        closed = controller.gripper_closed(cfg, action)
        grip = jnp.where(closed[:, None], self._grip_close, self._grip_open)
        q_old = s.q_cmd

        def substep(d, k):
            frac = (k + 1.0) / cfg.substeps
            q = q_old + frac * (q_new - q_old)
            ctrl = d.ctrl.at[:, sc.arm_ctrl].set(q).at[:, sc.gripper_ctrl].set(grip)
            d = d.replace(ctrl=ctrl)
            return jax.vmap(lambda d: mjx.step(self.mx, d))(d), None

        d, _ = jax.lax.scan(substep, d, jnp.arange(cfg.substeps, dtype=jnp.float32))

        # The check reads only qpos/qvel, so one kinematics pass after parking serves all.
        bad = ~(jnp.all(jnp.isfinite(d.qpos), -1) & jnp.all(jnp.isfinite(d.qvel), -1))
        bad = bad | (jnp.max(jnp.abs(jnp.nan_to_num(d.qvel, nan=1e9)), -1) > MAX_QVEL)
        d = d.replace(
            qpos=jnp.where(bad[:, None], self._home, d.qpos),
            qvel=jnp.where(bad[:, None], 0.0, d.qvel),
            qacc_warmstart=jnp.where(bad[:, None], 0.0, d.qacc_warmstart),
            ctrl=jnp.where(bad[:, None], self._home_ctrl, d.ctrl),
        )
        d = jax.vmap(lambda d: mjx.kinematics(self.mx, d))(d)
        q_new = jnp.where(bad[:, None], self._home[sc.arm_qpos], q_new)

        priv = self._privileged_of(d, s.task)
        ok = jax.vmap(tasks.success)(s.task, priv)
        active = ~s.done
        t = s.t + active.astype(jnp.int32)
        success = s.success | (ok & active & ~bad)
        failed = s.failed | (bad & active)
        done = s.done | success | failed | (t >= self._max_steps[s.task])
        length = jnp.where(active & done, t, s.length)
        return s._replace(
            data=d,
            q_cmd=q_new,
            closed=closed,
            t=t,
            success=success,
            done=done,
            failed=failed,
            length=length,
        )

    def _settle(self, s: EnvState, steps: int) -> EnvState:
        """``steps`` no-op control steps (zero motion, gripper open: the reference LIBERO
        evaluator's wait for objects to settle) that are not part of the episode: the step
        counter, success and length start again from zero afterwards. A world that went
        unstable while waiting stays failed and done (length 0)."""
        noop = jnp.zeros((self.num_envs, 7), jnp.float32).at[:, 6].set(-1.0)
        s1, _ = jax.lax.scan(lambda s, _: (self._step(s, noop), None), s, None, length=steps)
        zeros = jnp.zeros_like(s.t)
        return s1._replace(t=zeros, success=jnp.zeros_like(s.success), done=s1.failed, length=zeros)

    def _run_chunk(self, s: EnvState, actions: jnp.ndarray, record_video: bool = False):
        """Executes an action chunk (N, C, 7) open loop.

        Returns the new state and, if ``record_video``, the external-camera frames of the
        first ``video_envs`` worlds after every step (C, K, S, S, 3) uint8 (else None).
        """

        def body(s, a):
            s = self._step(s, a)
            frame = self._video_frame(s) if record_video else None
            return s, frame

        s, frames = jax.lax.scan(body, s, jnp.swapaxes(actions, 0, 1))
        return s, frames

    def _run_expert(
        self,
        s: EnvState,
        mem: experts.ExpertMemory,
        steps: int,
        record: bool = False,
        record_video: bool = False,
        action_noise: float | jnp.ndarray = 0.0,
        noise_hold: int = 1,
    ):
        """``steps`` closed-loop control steps of the scripted experts.

        Returns ``(state, memory, actions (T, N, 7), observations, frames)``; with
        ``record`` the observation before every step is rendered (dict of (T, N, ...)),
        else None; ``frames`` as in :meth:`run_chunk`.

        ``action_noise`` > 0 executes the expert's action plus Gaussian noise of that
        standard deviation (action units, on the six motion dimensions, clipped to
        [-1, 1]; the gripper command is left alone) while ``actions`` stays the expert's
        own, clean (noise injection as in DART, Laskey et al. 2017, and MimicGen's data
        generation): the expert then corrects from states a policy's errors lead to,
        and the demonstrations show the correction. One draw is held for ``noise_hold``
        control steps (1: white; the policy's chunk length: a drift like an open-loop
        chunk's bias). The draw depends only on the episode's key and step.
        """
        cfg = self.config.control
        noise_hold = int(noise_hold)
        if noise_hold < 1:
            raise ValueError(f"noise_hold must be >= 1, got {noise_hold}")

        def body(carry, _):
            s, mem = carry
            obs = self._observe(s) if record else None
            priv = self._privileged(s)
            a, mem = jax.vmap(lambda p, m: experts.act(cfg, p, m))(priv, mem)
            a = _hold_if_done(s, a)  # the label; the step below executes it plus the noise
            s = self._step(s, _hold_if_done(s, self._noisy(s, a, action_noise, noise_hold)))
            frame = self._video_frame(s) if record_video else None
            return (s, mem), (a, obs, frame)

        (s, mem), (acts, obs, frames) = jax.lax.scan(body, (s, mem), None, length=steps)
        return s, mem, acts, obs, frames

    @staticmethod
    def _noisy(s: EnvState, a: jnp.ndarray, std, hold: int) -> jnp.ndarray:
        """(N, 7) ``a`` plus the execution noise of :meth:`run_expert` (``a`` itself,
        exactly, at std 0)."""
        keys = jax.vmap(lambda k, t: jax.random.fold_in(jax.random.fold_in(k, _NOISE_TAG), t))(
            s.key, s.t // hold
        )
        n = jax.vmap(lambda k: jax.random.normal(k, (6,), a.dtype))(keys)
        noisy = a.at[:, :6].set(jnp.clip(a[:, :6] + std * n, -1.0, 1.0))
        return jnp.where(std > 0, noisy, a)

    def expert_memory(self, s: EnvState) -> experts.ExpertMemory:
        """Fresh expert memory for every world of ``s``."""
        return jax.vmap(experts.init_memory)(self.privileged(s))

    # ---- observation ---------------------------------------------------------------------

    def _privileged_of(self, d, task) -> state.Privileged:
        return jax.vmap(lambda d, t: state.privileged(self.ix, d, t))(d, task)

    def _privileged(self, s: EnvState) -> state.Privileged:
        """Batched :class:`~gam_jax.sim.state.Privileged` of every world."""
        return self._privileged_of(s.data, s.task)

    def _observe(self, s: EnvState) -> dict[str, jnp.ndarray]:
        """What a policy sees (batched): ``images`` (N, V, S, S, 3) uint8 with the noise
        perturbation applied, ``depth`` (N, V, S, S) metres (clean), ``proprio`` (N, 7),
        ``intrinsics`` (N, V, 3, 3), ``extrinsics`` (N, V, 4, 4)."""
        if self.renderer is None:
            raise RuntimeError("this BatchedEnv was built with render=False")
        out = self.renderer.render(self.mx, s.data, s.vis)
        keys = jax.vmap(jax.random.fold_in)(s.key, s.t)
        clean = out["images"]
        # add_noise leaves a world with std 0 untouched, but under vmap it still draws a
        # normal per pixel for it; a batch-level cond draws nothing when no world is noisy
        # (nominal batches, every axis but noise, noise at level 0).
        out["images"] = jax.lax.cond(
            jnp.any(s.vis.noise_std > 0),
            lambda: jax.vmap(perturb.add_noise)(keys, clean, s.vis.noise_std),
            lambda: clean,
        )
        out["proprio"] = jax.vmap(state.proprio)(self._privileged(s))
        return out

    def _video_frame(self, s: EnvState) -> jnp.ndarray:
        K = self.video_envs
        if not K:
            raise RuntimeError("this BatchedEnv was built with video_envs=0")
        d = s.data[:K]
        vis = jax.tree.map(lambda x: x[:K], s.vis)
        return self.video_renderer.render(self.mx, d, vis)["images"][:, 0]

    # ---- diagnostics ---------------------------------------------------------------------

    def buffer_use(self, s: EnvState) -> dict[str, int]:
        """Contacts in use (all worlds) and the most constraint rows of any world, against
        their capacities: overflow silently drops contacts."""
        impl = s.data._impl
        return {
            "contacts": int(np.max(np.asarray(impl.nacon))),
            "contacts_capacity": self.config.contacts_per_world * self.num_envs,
            "constraints": int(np.max(np.asarray(impl.nefc))),
            "constraints_capacity": self.config.constraints_per_world,
        }


# Folded into an episode's key for the expert's execution noise (the observation noise
# folds in the step alone: the streams stay apart).
_NOISE_TAG = 0x6E6F6973


def _hold_if_done(s: EnvState, action: jnp.ndarray) -> jnp.ndarray:
    """(N, 7) ``action`` with done worlds' rows replaced by "hold still": no motion, the
    gripper keeping its last command."""
    hold = jnp.zeros_like(action).at[:, 6].set(jnp.where(s.closed, 1.0, -1.0))
    return jnp.where(s.done[:, None], hold, action)


def episode_keys(seed: int, episode_ids: np.ndarray) -> jax.Array:
    """(N,) PRNG keys for global episode indices: an episode's randomness depends only
    on (seed, episode id), not on the batch it runs in."""
    base = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(episode_ids, jnp.uint32))
