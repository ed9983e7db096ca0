"""Privileged simulator state read off ``mjx.Data``: what predicates and experts use.

Success predicates and the scripted experts see object and fixture poses, the drawer
joint and the gripper, never images. Everything here is per world (use ``jax.vmap``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from gam_jax.sim import rotations, scene


class Privileged(NamedTuple):
    """Per-world state (shapes for one world).

    obj_pos (n_obj, 3), obj_mat (n_obj, 3, 3), obj_vel (n_obj, 3) linear velocity;
    fix_pos (n_fix, 3) and fix_yaw (n_fix,) of plate, basket, region, cabinet;
    drawer () opening in metres; handle (3,) drawer handle centre; drawer_axis (3,)
    opening direction (world); eef_pos (3,), eef_mat (3, 3); width () finger travel sum
    in metres (0 closed, 0.08 open); task () int32.
    """

    obj_pos: jnp.ndarray
    obj_mat: jnp.ndarray
    obj_vel: jnp.ndarray
    fix_pos: jnp.ndarray
    fix_yaw: jnp.ndarray
    drawer: jnp.ndarray
    handle: jnp.ndarray
    drawer_axis: jnp.ndarray
    eef_pos: jnp.ndarray
    eef_mat: jnp.ndarray
    width: jnp.ndarray
    task: jnp.ndarray


class Indices(NamedTuple):
    """Static integer indices into ``mjx.Data`` arrays (numpy, closed over in jit)."""

    object_body: np.ndarray
    object_dof: np.ndarray
    fixture_mocap: np.ndarray
    drawer_qpos: int
    drawer_joint: int
    handle_site: int
    eef_site: int
    finger_qpos: np.ndarray
    finger_sign: np.ndarray
    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    arm_joint: np.ndarray

    @classmethod
    def of(cls, sc: scene.Scene) -> Indices:
        m = sc.model
        return cls(
            object_body=sc.object_body,
            object_dof=sc.object_dof,
            fixture_mocap=sc.fixture_mocap,
            drawer_qpos=sc.drawer_qpos,
            drawer_joint=m.joint("drawer").id,
            handle_site=m.site("drawer_handle").id,
            eef_site=sc.eef_site,
            finger_qpos=sc.finger_qpos,
            finger_sign=np.array(sc.robot.finger_qpos_sign),
            arm_qpos=sc.arm_qpos,
            arm_dof=sc.arm_dof,
            arm_joint=sc.arm_joint_ids,
        )


def privileged(ix: Indices, d, task: jnp.ndarray) -> Privileged:
    """Reads :class:`Privileged` from one world's ``mjx.Data`` (after kinematics)."""
    obj_pos = d.xpos[ix.object_body]
    obj_mat = d.xmat[ix.object_body]
    obj_vel = jnp.stack([d.qvel[a : a + 3] for a in ix.object_dof])
    fix_pos = d.mocap_pos[ix.fixture_mocap]
    fix_yaw = rotations.yaw_of(rotations.quat_to_mat(d.mocap_quat[ix.fixture_mocap]))
    width = jnp.sum(d.qpos[ix.finger_qpos] * jnp.asarray(ix.finger_sign, d.qpos.dtype))
    return Privileged(
        obj_pos=obj_pos,
        obj_mat=obj_mat,
        obj_vel=obj_vel,
        fix_pos=fix_pos,
        fix_yaw=fix_yaw,
        drawer=d.qpos[ix.drawer_qpos],
        handle=d.site_xpos[ix.handle_site],
        drawer_axis=d.xaxis[ix.drawer_joint],
        eef_pos=d.site_xpos[ix.eef_site],
        eef_mat=d.site_xmat[ix.eef_site].reshape(3, 3),
        width=width,
        task=task,
    )


# Recorded in make_demos.json: demonstrations of another convention do not match what the
# simulator gives a policy now (launch/pretrain.py refuses to train on them).
PROPRIO_ROTATION = "rotvec_down"


def proprio(p: Privileged) -> jnp.ndarray:
    """(7,) float32 [eef pos 3, eef rotation vector 3, gripper width 1] (the data layout).

    The rotation vector is :func:`rotations.mat_to_rotvec_down`: continuous for the
    downward poses of these tasks, where the [0, pi] axis-angle flips sign at every
    crossing of the half turn (a jump a policy would have to learn to ignore)."""
    return jnp.concatenate(
        [p.eef_pos, rotations.mat_to_rotvec_down(p.eef_mat), p.width[None]]
    ).astype(jnp.float32)


OBJECT_HALF_HEIGHT = np.array(
    [size[2] if kind == "box" else size[1] for kind, size, _, _ in scene.OBJECTS.values()]
)
