"""The experts' execution noise (``BatchedEnv._noisy``), as a pure function of keys and steps."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.sim import policies
from gam_jax.sim.env import BatchedEnv, episode_keys

N = 64


def _state(t):
    return SimpleNamespace(key=episode_keys(0, np.arange(N)), t=jnp.full((N,), t, jnp.int32))


def _actions():
    a = jax.random.uniform(jax.random.key(1), (N, 7), minval=-0.5, maxval=0.5)
    return a.at[:, 6].set(jnp.where(jnp.arange(N) % 2 == 0, 1.0, -1.0))


def test_zero_noise_is_the_action_exactly():
    a = _actions()
    np.testing.assert_array_equal(BatchedEnv._noisy(_state(3), a, 0.0, 1), a)


def test_noise_size_gripper_clipping():
    a = _actions()
    out = np.asarray(BatchedEnv._noisy(_state(3), a, 0.2, 1))
    np.testing.assert_array_equal(out[:, 6], np.asarray(a[:, 6]))  # gripper untouched
    d = out[:, :6] - np.asarray(a[:, :6])
    assert 0.15 < d.std() < 0.25, d.std()  # 384 draws of std 0.2
    big = np.asarray(BatchedEnv._noisy(_state(3), a, 1.0, 1))
    assert np.abs(big[:, :6]).max() <= 1.0 and (np.abs(big[:, :6]) == 1.0).any()


def test_draws_are_held_for_noise_hold_steps_and_differ_by_world():
    a = jnp.zeros((N, 7))

    def noise(t, hold):
        return np.asarray(BatchedEnv._noisy(_state(t), a, 0.1, hold))[:, :6]

    np.testing.assert_array_equal(noise(0, 8), noise(7, 8))
    assert np.abs(noise(8, 8) - noise(7, 8)).min() > 0
    assert np.abs(noise(1, 1) - noise(0, 1)).min() > 0
    n = noise(0, 1)
    assert np.abs(n[1:] - n[:-1]).min() > 0  # every world its own draw


def test_expert_policy_checks_its_noise():
    assert policies.ExpertPolicy().action_noise == 0.0
    p = policies.ExpertPolicy(0.1, 8)
    assert (p.action_noise, p.noise_hold) == (0.1, 8)
    with pytest.raises(ValueError, match="action_noise must be >= 0"):
        policies.ExpertPolicy(-0.1)
    with pytest.raises(ValueError, match="noise_hold must be >= 1"):
        policies.ExpertPolicy(0.1, 0)
