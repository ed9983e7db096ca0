"""make_demos' progress: gam_jax.sim.demos.rollouts reports control steps while a batch
runs (a bar of episodes jumped from 0 to the batch size when its worlds ended together).
A stand-in environment: no simulation, worlds that end after 1-3 chunks, all failing."""

from __future__ import annotations

import types

import numpy as np

from gam_jax.sim import demos, tasks


class _Env:
    """What rollouts uses of a BatchedEnv; world j is done after (j % 3) + 1 chunks."""

    def __init__(self, num_envs: int):
        self.num_envs = num_envs
        self.renderer = object()
        self.config = types.SimpleNamespace(depth=True, control=None)
        self.noise = set()  # the (action_noise, noise_hold) of every run_expert call

    def reset(self, keys, task, *_):
        return types.SimpleNamespace(calls=0, done=np.zeros(self.num_envs, bool))

    def expert_memory(self, s):
        return None

    def run_expert(self, s, mem, steps, record, action_noise, noise_hold):
        self.noise.add((action_noise, noise_hold))
        n = s.calls + 1
        done = (np.arange(self.num_envs) % 3) + 1 <= n
        s = types.SimpleNamespace(
            calls=n, done=done, success=np.zeros(self.num_envs, bool), length=np.zeros(1)
        )
        obs = {"depth": np.ones((steps, self.num_envs, 2, 2), np.float32)}
        return s, mem, np.zeros((steps, self.num_envs, 7)), obs, None


def test_rollouts_report_control_steps_as_they_run():
    names, episodes, N, chunk = ("lift_can", "close_drawer"), 3, 4, 8
    reported: list[int] = []
    out = list(demos.rollouts(_Env(N), names, episodes, chunk=chunk, on_steps=reported.append))
    assert len(out) == len(names) * episodes and not any(ok for _, _, ok in out)
    budget = demos.control_steps(names, episodes, N, chunk)
    assert sum(reported) == budget  # the bar ends full
    # Batch 1 (4 worlds, the last done after 3 chunks) reports 3 chunks as they run, then
    # the rest of its budget; batch 2 (2 real worlds, done after 1 and 2 chunks) 2 and the rest.
    assert reported[:3] == [chunk] * 3 and reported[4:6] == [chunk] * 2 and len(reported) == 7
    limit = int(tasks.max_steps_table()[tasks.task_ids(names)].max())
    assert budget == 2 * (-(-limit // chunk) * chunk)


def test_rollouts_pass_the_execution_noise_to_every_chunk():
    env = _Env(4)
    list(demos.rollouts(env, ("lift_can",), 2, chunk=8))
    assert env.noise == {(0.0, 1)}
    env = _Env(4)
    list(demos.rollouts(env, ("lift_can",), 2, chunk=8, action_noise=0.05, noise_hold=8))
    assert env.noise == {(0.05, 8)}


def test_skipped_batches_report_their_budget():
    names = ("lift_can",)
    reported: list[int] = []
    out = list(
        demos.rollouts(_Env(2), names, 2, chunk=8, skip=lambda e: True, on_steps=reported.append)
    )
    assert [ok for _, _, ok in out] == [True, True]
    assert reported == [demos.control_steps(names, 2, 2, 8)]
