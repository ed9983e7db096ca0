"""Rotation helpers in jax.numpy (MuJoCo quaternion order w, x, y, z).

All functions act on the trailing axes and broadcast over leading ones.
"""

from __future__ import annotations

import jax.numpy as jnp

_EPS = 1e-9


def quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def axis_angle_to_mat(v: jnp.ndarray) -> jnp.ndarray:
    """(..., 3) rotation vectors (axis * angle, radians) -> (..., 3, 3), by Rodrigues."""
    theta = jnp.linalg.norm(v, axis=-1)[..., None, None]
    safe = jnp.maximum(theta, _EPS)
    K = _skew(v / safe[..., 0])
    eye = jnp.eye(3, dtype=v.dtype)
    rot = eye + jnp.sin(safe) * K + (1 - jnp.cos(safe)) * (K @ K)
    return jnp.where(theta < 1e-7, eye + _skew(v), rot)


def _skew(v: jnp.ndarray) -> jnp.ndarray:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)],
        -2,
    )


def mat_to_axis_angle(R: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 3) rotation vectors with angle in [0, pi].

    Goes through the quaternion, which stays accurate near 0 and pi.
    """
    return quat_to_axis_angle(mat_to_quat(R))


def mat_to_quat(R: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) -> (..., 4) unit quaternions (w >= 0), Shepperd's method."""
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack(
        [
            jnp.stack(
                [
                    1 + tr,
                    R[..., 2, 1] - R[..., 1, 2],
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 1, 0] - R[..., 0, 1],
                ],
                -1,
            ),
            jnp.stack(
                [
                    R[..., 2, 1] - R[..., 1, 2],
                    1 + m00 - m11 - m22,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                ],
                -1,
            ),
            jnp.stack(
                [
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 0, 1] + R[..., 1, 0],
                    1 - m00 + m11 - m22,
                    R[..., 1, 2] + R[..., 2, 1],
                ],
                -1,
            ),
            jnp.stack(
                [
                    R[..., 1, 0] - R[..., 0, 1],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        -2,
    )  # (..., 4 candidates, 4)
    diag = jnp.stack([tr, m00, m11, m22], -1)
    best = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., :1] < 0, -q, q)


def quat_to_axis_angle(q: jnp.ndarray, hemisphere: int = 0) -> jnp.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3) rotation vectors.

    ``hemisphere``: the component made >= 0 to pick one of q, -q: 0 (w) gives angles in
    [0, pi]; another gives angles in [0, 2 pi), continuous where w changes sign
    (:func:`mat_to_rotvec_down`)."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    q = jnp.where(q[..., hemisphere : hemisphere + 1] < 0, -q, q)
    vec = q[..., 1:]
    s = jnp.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2 * jnp.arctan2(s, q[..., :1])
    # angle / sin(angle / 2) -> 2 as s -> 0
    scale = jnp.where(s < 1e-7, 2.0, angle / jnp.maximum(s, 1e-12))
    return vec * scale


def mat_to_rotvec_down(R: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) -> (..., 3) rotation vectors continuous around a gripper pointing down.

    :func:`mat_to_axis_angle` keeps the angle in [0, pi], so at a half turn (the Panda's
    hand pointing down is about pi about world x) the axis flips sign whenever the angle
    crosses pi: the proprio's x component jumped between +pi and -pi 6-9 times in one
    lift_can demonstration. Here the quaternion's sign is chosen by its x component
    instead of w (angle in [0, 2 pi)), so every pose of a downward gripper with a yaw in
    (-pi, pi) and a small tilt maps continuously, and ``axis_angle_to_mat`` of the result
    is still R.
    """
    return quat_to_axis_angle(mat_to_quat(R), hemisphere=1)


def yaw_of(R: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) -> (...) heading of the body x axis about world z."""
    return jnp.arctan2(R[..., 1, 0], R[..., 0, 0])


def rot_z(yaw: jnp.ndarray) -> jnp.ndarray:
    """(...) angles -> (..., 3, 3) rotations about world z."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack(
        [
            jnp.stack([c, -s, zero], -1),
            jnp.stack([s, c, zero], -1),
            jnp.stack([zero, zero, one], -1),
        ],
        -2,
    )


def wrap_angle(a: jnp.ndarray, period: float | jnp.ndarray = 2 * jnp.pi) -> jnp.ndarray:
    """Wraps ``a`` into [-period/2, period/2)."""
    return (a + period / 2) % period - period / 2
