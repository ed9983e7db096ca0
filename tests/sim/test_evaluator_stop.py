"""evaluator.run's per-batch callback on a stand-in environment (no MJX-Warp world is
built): it sees every finished batch, and returning False ends the run with the finished
episodes alone, marked ``stopped`` (what a caller's time budget relies on)."""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from gam_jax.sim import evaluator, policies


class _State(NamedTuple):
    t: jnp.ndarray
    done: jnp.ndarray
    success: jnp.ndarray
    failed: jnp.ndarray
    length: jnp.ndarray
    task: jnp.ndarray


class _Env:
    """The calls evaluator.run makes, on (N,) counters: every episode ends after one
    8-step chunk, a success when its task index is even."""

    video_envs = 0

    def __init__(self, n: int):
        self.num_envs = n

    def reset(self, keys, task, axis, level):
        z = jnp.zeros((self.num_envs,), jnp.int32)
        no = jnp.zeros((self.num_envs,), bool)
        return _State(z, no, no, no, z, jnp.asarray(task))

    def _observe(self, s):
        n = self.num_envs
        return {"images": jnp.zeros((n, 2, 8, 8, 3), jnp.uint8), "proprio": jnp.zeros((n, 7))}

    def run_chunk(self, s, a, record_video=False):
        t = s.t + a.shape[1]
        done = jnp.ones_like(s.done)
        return s._replace(t=t, done=done, success=s.task % 2 == 0, length=t), None


def _zeros(obs):
    return np.zeros((obs["proprio"].shape[0], 8, 7), np.float32)


def test_on_batch_sees_each_batch_and_false_stops_the_run():
    cfg = evaluator.EvalConfig(suite="all", episodes=1, max_steps=8)  # 10 episodes
    seen = []

    def on_batch(partial):
        seen.append(partial)
        return len(seen) < 2  # stop after the second batch

    out = evaluator.run(_Env(4), policies.FunctionPolicy(_zeros), cfg, False, on_batch)
    assert [len(p["task"]) for p in seen] == [4, 8]
    assert [len(p["timing"]["batch_seconds"]) for p in seen] == [1, 2]
    assert seen[0]["stopped"] and seen[0]["planned_episodes"] == 10
    assert out["stopped"] and out["planned_episodes"] == 10 and len(out["success"]) == 8
    assert out["task"].tolist() == list(range(8))  # the plan's first episodes
    assert out["success"].tolist() == [t % 2 == 0 for t in range(8)]
    r = evaluator.rates(out)
    assert (r["episodes"], r["batches"], r["env_steps"]) == (8, 2, 2 * 4 * 8)


def test_a_run_without_stop_is_complete():
    cfg = evaluator.EvalConfig(suite="all", episodes=1, max_steps=8)
    seen = []
    out = evaluator.run(_Env(4), policies.FunctionPolicy(_zeros), cfg, False, seen.append)
    # 10 episodes on 4 worlds: 3 batches (the last one padded), the callback after each.
    assert [len(p["task"]) for p in seen] == [4, 8, 10]
    assert not out["stopped"] and len(out["success"]) == 10 == out["planned_episodes"]
