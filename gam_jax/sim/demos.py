"""Scripted-expert demonstrations in the sim RLDS layout (:mod:`gam_jax.data.schema`).

Experts run closed loop in batches of ``num_envs`` worlds; both cameras and depth are
rendered before every control step. A demonstration step ``t`` pairs the observation
before the step with the action taken (metres / radians, gripper +1 close / -1 open,
robosuite's convention); the episode ends at the step that reached success. Only
successful episodes are written (failures are counted). Episode ``i`` has the
randomness of ``(seed, i)``, so a resumed run rewrites nothing and skips what exists.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import jax.numpy as jnp
import numpy as np

from gam_jax.data.writer import depth_to_mm
from gam_jax.sim import tasks
from gam_jax.sim.env import BatchedEnv, episode_keys
from gam_jax.sim.policies import to_physical_units


@dataclasses.dataclass
class Episode:
    """One demonstration: ``steps`` is the writer's dict of (T, ...) arrays."""

    episode_id: str
    task: str
    language: str
    steps: dict[str, np.ndarray]
    source: str


def _batches(task_names, episodes_per_task: int, num_envs: int):
    """(plan, [(episode indices (N,), real (N,) bool)] per batch of ``num_envs`` worlds)."""
    plan = np.tile(tasks.task_ids(task_names), episodes_per_task)
    n = len(plan)
    out = []
    for start in range(0, n, num_envs):
        idx = np.arange(start, start + num_envs)
        real = idx < n
        out.append((np.where(real, idx, n - 1), real))
    return plan, out


def control_steps(task_names, episodes_per_task: int, num_envs: int, chunk: int = 8) -> int:
    """The control steps :func:`rollouts` reports through ``on_steps`` in all: per batch,
    its longest task's step limit in whole chunks (a progress bar's total)."""
    plan, batches = _batches(task_names, episodes_per_task, num_envs)
    limits = tasks.max_steps_table()
    return sum(-(-int(limits[plan[idx]].max()) // chunk) * chunk for idx, _ in batches)


def rollouts(
    env: BatchedEnv,
    task_names,
    episodes_per_task: int,
    seed: int = 0,
    chunk: int = 8,
    skip=None,
    on_steps=None,
    action_noise: float = 0.0,
    noise_hold: int = 1,
) -> Iterator[tuple[Episode | None, str, bool]]:
    """Yields ``(episode or None, episode_id, success)`` for every planned episode.

    Args:
      env: a rendering :class:`BatchedEnv` (its image size is the dataset's).
      task_names: tasks to demonstrate; episodes are interleaved over tasks.
      episodes_per_task: attempts per task.
      seed: base seed.
      chunk: control steps per jitted call.
      skip: optional predicate on an episode id; batches whose episodes all pass it are
        not simulated (resume).
      on_steps: optional ``f(n)`` called after every ``n`` control steps of a batch (a
        batch that ends early or is skipped reports the rest of its budget), so that
        progress shows while a batch runs, not only when its episodes end together; they
        add up to :func:`control_steps`.
      action_noise, noise_hold: execution noise of the experts (the recorded actions stay
        clean; :meth:`~gam_jax.sim.env.BatchedEnv.run_expert`); an episode's noise depends
        only on its key, so resuming reproduces it.
    """
    if env.renderer is None or not env.config.depth:
        raise ValueError("make_demos needs a BatchedEnv with render=True and depth=True")
    N = env.num_envs
    plan, batches = _batches(task_names, episodes_per_task, N)
    control = env.config.control
    report = on_steps or (lambda n: None)
    noise = dict(action_noise=float(action_noise), noise_hold=int(noise_hold))
    for idx, real in batches:
        eids = [f"episode_{i:07d}" for i in idx]
        task = plan[idx]
        budget = -(-int(tasks.max_steps_table()[task].max()) // chunk) * chunk
        if skip is not None and all(skip(e) for e, r in zip(eids, real, strict=True) if r):
            for e, r in zip(eids, real, strict=True):
                if r:
                    yield None, e, True
            report(budget)
            continue
        s = env.reset(
            episode_keys(seed, idx),
            jnp.asarray(task),
            jnp.full(N, -1, jnp.int32),
            jnp.zeros(N, jnp.int32),
        )
        mem = env.expert_memory(s)
        # Per-world buffers, emitted as soon as the world is done (memory stays at the
        # unfinished worlds' steps; depth is kept as uint16 millimetres).
        bufs: dict[int, dict[str, list[np.ndarray]]] = {j: {} for j in np.flatnonzero(real)}
        ran = 0
        nxt = env.run_expert(s, mem, steps=chunk, record=True, **noise)
        for c0 in range(0, budget, chunk):
            if not bufs:
                break
            s, mem, acts, obs, _ = nxt
            # The next chunk is dispatched before this one's host work (the copies below and
            # the writer's), so the device simulates while the host works; at a batch's end
            # one chunk more than needed is simulated and dropped.
            if c0 + chunk < budget:
                nxt = env.run_expert(s, mem, steps=chunk, record=True, **noise)
            ran += chunk
            report(chunk)
            obs = {k: np.asarray(v) for k, v in obs.items()}
            obs["depth"] = depth_to_mm(obs["depth"])
            obs["action"] = np.asarray(acts)
            done, success = np.asarray(s.done), np.asarray(s.success)
            for j in list(bufs):
                for k, v in obs.items():  # a copy: a view would keep the whole batch alive
                    bufs[j].setdefault(k, []).append(v[:, j].copy())
                if not done[j]:
                    continue
                b = bufs.pop(j)
                name = tasks.TASK_NAMES[task[j]]
                if not success[j]:
                    yield None, eids[j], False
                    continue
                cat = {k: np.concatenate(v, 0) for k, v in b.items()}
                yield (
                    Episode(
                        episode_id=eids[j],
                        task=name,
                        language=tasks.TASKS[name].instruction,
                        steps=_episode_steps(cat, int(np.asarray(s.length)[j]), control),
                        source=f"gam_jax.sim seed={seed} episode={int(idx[j])} "
                        f"robot={env.config.scene.robot}",
                    ),
                    eids[j],
                    True,
                )
        if bufs:  # cannot happen: every world is done by its task's step limit
            raise RuntimeError(f"{[eids[j] for j in bufs]} did not finish in {budget} steps")
        report(budget - ran)


def _episode_steps(cat: dict[str, np.ndarray], T: int, control) -> dict[str, np.ndarray]:
    img, depth = cat["images"][:T], cat["depth"][:T]
    K, E = cat["intrinsics"][:T], cat["extrinsics"][:T]
    action = to_physical_units(cat["action"][:T], control)
    action[:, 6] = np.where(action[:, 6] > control.gripper_threshold, 1.0, -1.0)
    return {
        "image_external": img[:, 0],
        "image_wrist": img[:, 1],
        "depth_external": depth[:, 0],
        "depth_wrist": depth[:, 1],
        "intrinsics_external": K[0, 0],
        "intrinsics_wrist": K[0, 1],
        "extrinsics_external": E[:, 0],
        "extrinsics_wrist": E[:, 1],
        "proprio": cat["proprio"][:T].astype(np.float32),
        "action": action.astype(np.float32),
        "is_terminal": np.arange(T) == T - 1,
        "reward": (np.arange(T) == T - 1).astype(np.float32),
    }
