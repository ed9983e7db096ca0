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


def rollouts(
    env: BatchedEnv, task_names, episodes_per_task: int, seed: int = 0, chunk: int = 8, skip=None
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
    """
    if env.renderer is None or not env.config.depth:
        raise ValueError("make_demos needs a BatchedEnv with render=True and depth=True")
    ids = tasks.task_ids(task_names)
    plan = np.tile(ids, episodes_per_task)
    n, N = len(plan), env.num_envs
    control = env.config.control
    for start in range(0, n, N):
        idx = np.arange(start, start + N)
        real = idx < n
        idx = np.where(real, idx, n - 1)
        eids = [f"episode_{i:07d}" for i in idx]
        if skip is not None and all(skip(e) for e, r in zip(eids, real, strict=True) if r):
            for e, r in zip(eids, real, strict=True):
                if r:
                    yield None, e, True
            continue
        task = plan[idx]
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
        limit = int(tasks.max_steps_table()[task].max())
        for _ in range(0, limit, chunk):
            if not bufs:
                break
            s, mem, acts, obs, _ = env.run_expert(s, mem, steps=chunk, record=True)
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
            raise RuntimeError(f"{[eids[j] for j in bufs]} did not finish in {limit} steps")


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
