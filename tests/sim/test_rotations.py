"""Rotation helpers against MuJoCo's own conversions."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from gam_jax.sim import rotations as R


def test_against_mujoco():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q)
        mat = mat.reshape(3, 3)
        vel = np.zeros(3)
        mujoco.mju_quat2Vel(vel, q, 1.0)
        np.testing.assert_allclose(R.quat_to_mat(jnp.asarray(q)), mat, atol=1e-6)
        np.testing.assert_allclose(R.mat_to_quat(jnp.asarray(mat)), q, atol=1e-6)
        np.testing.assert_allclose(R.mat_to_axis_angle(jnp.asarray(mat)), vel, atol=1e-5)
        np.testing.assert_allclose(R.axis_angle_to_mat(jnp.asarray(vel)), mat, atol=1e-6)


def test_small_and_half_turn_angles():
    v = jnp.asarray([1e-9, 0.0, 0.0])
    np.testing.assert_allclose(R.mat_to_axis_angle(R.axis_angle_to_mat(v)), v, atol=1e-8)
    half = jnp.asarray([0.0, 0.0, np.pi])
    out = R.mat_to_axis_angle(R.axis_angle_to_mat(half))
    assert abs(abs(float(out[2])) - np.pi) < 1e-5
    assert float(R.yaw_of(R.rot_z(jnp.asarray(0.7)))) == pytest.approx(0.7, abs=1e-6)


def test_rotvec_down_is_continuous_where_axis_angle_flips():
    # A downward gripper (pi about x) swept in yaw and rocked in tilt through the half turn.
    t = np.linspace(0, 1, 400)
    yaw, tilt = 1.2 * np.sin(2 * np.pi * t), 0.05 * np.sin(14 * np.pi * t)
    down = R.axis_angle_to_mat(jnp.asarray([np.pi, 0.0, 0.0]))
    mats = jnp.stack(
        [
            R.rot_z(jnp.asarray(y)) @ R.axis_angle_to_mat(jnp.asarray([0.0, a, 0.0])) @ down
            for y, a in zip(yaw, tilt, strict=True)
        ]
    )
    old, new = np.asarray(R.mat_to_axis_angle(mats)), np.asarray(R.mat_to_rotvec_down(mats))
    assert np.abs(np.diff(old, axis=0)).max() > 3.0  # the flips this replaces
    assert np.abs(np.diff(new, axis=0)).max() < 0.1
    np.testing.assert_allclose(R.axis_angle_to_mat(jnp.asarray(new)), mats, atol=1e-5)
