"""The two Panda variants as ``mujoco.MjSpec`` s with one interface.

Both variants end up with the same control interface: seven joint-position actuators
(the differential-IK controller writes joint targets), a gripper driven by finger
position targets, gravity compensation on every robot body, an ``eef`` site between the
fingertips whose frame is z = approach direction, y = finger closing axis, and a
``wrist`` camera on the hand. The hand and fingertip pads collide with everything in the
scene; the arm links (``link0`` .. ``link7``) collide with the table, objects and fixtures
through capsules fitted to their collision meshes (:func:`fit_link_capsules`), never with
each other or the hand. No mesh geom collides: mesh contacts would add convex-collision
kernels to every world and minutes of kernel compilation.

* ``robosuite`` (default): robosuite 1.5.2's Panda (``robots/panda/robot.xml``) and
  gripper (``grippers/panda_gripper.xml``), the meshes LIBERO and MimicGen were
  recorded with. robosuite drives it with torque motors and its OSC controller; here
  they are replaced by position servos with Menagerie's gains.
* ``menagerie``: MuJoCo Menagerie's ``mjx_panda.xml`` (position servos, primitive
  fingertip pads, a tendon-free gripper coupled by an equality constraint).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np

from gam_jax.sim import assets

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
# robosuite's default Panda start (robots/panda: init_qpos), also LIBERO's.
HOME_QPOS = (0.0, np.pi / 16, 0.0, -np.pi / 2 - np.pi / 3, 0.0, np.pi - 0.2, np.pi / 4)
# Joint torque limits (Franka datasheet, as Menagerie); the servo gains are set from the
# joint-space inertia by gam_jax.sim.scene.
ARM_FORCE = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
FINGER_OPEN = 0.04  # metres per finger
WRIST_OFFSET = 0.05  # wrist camera off the gripper axis, metres
WRIST_TILT_DEG = 12.0
WRIST_FOVY = 75.0

# Contact bits. The hand and fingers collide with bit 0 (contype = conaffinity = COLLIDE);
# the arm link capsules have contype ARM_COLLIDE and conaffinity 0, so they touch only
# geoms whose conaffinity has ARM_COLLIDE: the table, objects and fixtures
# (ENV_CONAFFINITY, set by gam_jax.sim.scene), not each other nor the hand.
COLLIDE = 1
ARM_COLLIDE = 2
ENV_CONAFFINITY = COLLIDE | ARM_COLLIDE
ARM_BODIES = tuple(f"link{i}" for i in range(8))
# Whether robots.load gives the arm links collision capsules (its default; the timing
# measurements and tests flip it for the without-arm-collisions baseline).
ARM_COLLISION = True
# A link gets two capsules when they enclose its collision mesh in at most this fraction
# of the volume of the best single capsule (the L-shaped links 1-6), else one.
TWO_CAPSULE_VOLUME = 0.8
GRIPPER_PREFIX = "gripper0_"  # as robosuite names its first gripper
PAD_SOLREF = [0.01, 1.0]
PAD_SOLIMP = [0.99, 0.995, 0.01, 0.5, 2.0]


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """A Panda spec plus the names the rest of the simulator addresses.

    ``gripper_ctrl_open/close``: the ctrl values of the gripper actuators (in
    ``gripper_actuators`` order) for an open and a closed hand.
    """

    spec: mujoco.MjSpec
    name: str
    finger_joints: tuple[str, str]
    arm_actuators: tuple[str, ...]
    gripper_actuators: tuple[str, ...]
    gripper_ctrl_open: tuple[float, ...]
    gripper_ctrl_close: tuple[float, ...]
    hand_body: str
    finger_bodies: tuple[str, str]
    finger_qpos_sign: tuple[float, float]  # width = sum(sign * qpos)
    pad_geom: str  # a fingertip pad: the eef site sits at the pads' depth


def _absolute_mesh_paths(spec: mujoco.MjSpec, folder: Path) -> None:
    for mesh in spec.meshes:
        if mesh.file and not Path(mesh.file).is_absolute():
            mesh.file = str(folder / mesh.file)
    spec.meshdir = ""


def _robosuite() -> RobotSpec:
    root = assets.robosuite_assets()
    spec = mujoco.MjSpec.from_file(str(root / "robots/panda/robot.xml"))
    _absolute_mesh_paths(spec, root / "robots/panda")
    grip = mujoco.MjSpec.from_file(str(root / "grippers/panda_gripper.xml"))
    _absolute_mesh_paths(grip, root / "grippers")
    for s in list(grip.sensors):
        grip.delete(s)  # force/torque sensors on a site: unused, and cost a pass
    for a in list(spec.actuators):
        spec.delete(a)  # torque motors; replaced by position servos below
    for c in list(spec.cameras):
        spec.delete(c)
    frame = spec.body("right_hand").add_frame()
    spec.attach(grip, frame=frame, prefix=GRIPPER_PREFIX)
    for j, f in zip(ARM_JOINTS, ARM_FORCE, strict=True):
        jnt = spec.joint(j)
        jnt.armature = 0.1  # as Menagerie: stabilises the stiff servos at 5 ms steps
        spec.add_actuator(
            name=f"act_{j}",
            target=j,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE,
            gainprm=[1.0] + [0.0] * 9,  # stiffness and damping set by scene._tune_servos
            biasprm=[0.0, -1.0, 0.0] + [0.0] * 7,
            ctrlrange=list(jnt.range),
            ctrllimited=True,
            forcerange=[-f, f],
            forcelimited=True,
        )
    for g in spec.geoms:
        if g.contype or g.conaffinity:  # robosuite marks collision meshes group 0
            g.group = 3
            g.contype, g.conaffinity = 0, 0
    # The hand collides as a box fitted to its collision mesh's bounding box (MuJoCo fits
    # a primitive geom that names a mesh): mesh contacts would add convex-collision
    # kernels to every world and minutes of kernel compilation.
    # The fingers grasp with their pads only: a box fitted to the tapered finger mesh
    # would stick 6.5 mm inside the pads and take every grasp contact (at friction 1
    # instead of the pads' 2). Menagerie's Panda also grasps with pad boxes.
    spec.compiler.fitaabb = True
    for name in ("hand_collision", "finger1_pad_collision", "finger2_pad_collision"):
        g = spec.geom(GRIPPER_PREFIX + name)
        if g.meshname:
            g.type = mujoco.mjtGeom.mjGEOM_BOX
        else:  # the pads: Menagerie's stiff, critically damped pad contacts (robosuite's
            # solref 0.01 0.5 is underdamped and let shaken objects walk out of the grasp)
            g.solref = PAD_SOLREF
            g.solimp = PAD_SOLIMP
            g.condim = 4
        g.contype, g.conaffinity = COLLIDE, COLLIDE
    return RobotSpec(
        spec=spec,
        name="robosuite",
        finger_joints=(GRIPPER_PREFIX + "finger_joint1", GRIPPER_PREFIX + "finger_joint2"),
        arm_actuators=tuple(f"act_{j}" for j in ARM_JOINTS),
        gripper_actuators=(
            GRIPPER_PREFIX + "gripper_finger_joint1",
            GRIPPER_PREFIX + "gripper_finger_joint2",
        ),
        gripper_ctrl_open=(FINGER_OPEN, -FINGER_OPEN),
        gripper_ctrl_close=(0.0, 0.0),
        hand_body=GRIPPER_PREFIX + "right_gripper",
        finger_bodies=(GRIPPER_PREFIX + "leftfinger", GRIPPER_PREFIX + "rightfinger"),
        finger_qpos_sign=(1.0, -1.0),
        pad_geom=GRIPPER_PREFIX + "finger1_pad_collision",
    )


def _menagerie(path: str | None) -> RobotSpec:
    root = assets.menagerie_panda(path)
    spec = mujoco.MjSpec.from_file(str(root / "mjx_panda.xml"))
    _absolute_mesh_paths(spec, root / "assets")
    for light in list(spec.lights):
        spec.delete(light)  # the scene brings its own (perturbable) lights
    for g in spec.geoms:
        if g.contype or g.conaffinity:
            g.contype, g.conaffinity = COLLIDE, COLLIDE
    return RobotSpec(
        spec=spec,
        name="menagerie",
        finger_joints=("finger_joint1", "finger_joint2"),
        arm_actuators=tuple(f"actuator{i}" for i in range(1, 8)),
        gripper_actuators=("actuator8",),
        gripper_ctrl_open=(FINGER_OPEN,),
        gripper_ctrl_close=(0.0,),
        hand_body="hand",
        finger_bodies=("left_finger", "right_finger"),
        finger_qpos_sign=(1.0, 1.0),
        pad_geom="left_finger_pad",
    )


def load(
    robot: str = "robosuite", menagerie_path: str | None = None, arm_collision: bool | None = None
) -> RobotSpec:
    """The Panda spec of ``robot`` (one of :data:`gam_jax.sim.assets.ROBOTS`).

    arm_collision: give the arm links collision capsules (default :data:`ARM_COLLISION`).
    """
    if robot == "robosuite":
        r = _robosuite()
    elif robot == "menagerie":
        r = _menagerie(menagerie_path)
    else:
        raise ValueError(f"robot must be one of {assets.ROBOTS}, got {robot!r}")
    for b in r.spec.bodies:
        if b.name != "world":
            b.gravcomp = 1.0  # the servos then track without gravity sag
    # Closed fingertips touch each other: contacts that cost solver rows in every world.
    r.spec.add_exclude(bodyname1=r.finger_bodies[0], bodyname2=r.finger_bodies[1])
    if r.name == "robosuite":
        r.spec.add_exclude(
            bodyname1=GRIPPER_PREFIX + "finger_joint1_tip",
            bodyname2=GRIPPER_PREFIX + "finger_joint2_tip",
        )
    if ARM_COLLISION if arm_collision is None else arm_collision:
        _add_link_capsules(r)
    _add_eef_site_and_wrist_camera(r)
    return r


def _covering_capsule(p: np.ndarray, axis: np.ndarray):
    """The capsule along ``axis`` that encloses the points ``p`` (n, 3): its axis line
    passes through the (approximate, Badoiu-Clarkson) minimal enclosing circle centre of
    the points projected across ``axis``; the radius is that circle's, and the segment is
    as short as still encloses every point. Returns (from, to, radius, volume)."""
    axis = axis / np.linalg.norm(axis)
    t = p @ axis
    q = p - np.outer(t, axis)
    c = q.mean(0)
    for k in range(1, 300):
        far = q[np.argmax(np.linalg.norm(q - c, axis=1))]
        c = c + (far - c) / (k + 1)
    rad = np.linalg.norm(q - c, axis=1)
    r = float(rad.max())
    slack = np.sqrt(np.maximum(r * r - rad * rad, 0.0))
    t0, t1 = float(np.min(t + slack)), float(np.max(t - slack))
    if t0 > t1:
        t0 = t1 = 0.5 * (t0 + t1)
    vol = np.pi * r * r * (t1 - t0) + 4.0 / 3.0 * np.pi * r**3
    return c + t0 * axis, c + t1 * axis, r, vol


def _best_capsule(p: np.ndarray):
    """The smallest enclosing capsule of ``p`` along the body axes or the principal axis."""
    _, _, vt = np.linalg.svd(p - p.mean(0), full_matrices=False)
    return min((_covering_capsule(p, a) for a in (*np.eye(3), vt[0])), key=lambda x: x[3])


def _two_means(p: np.ndarray) -> np.ndarray:
    """Labels (0/1) of a deterministic 2-means split, seeded at two far-apart points."""
    i = int(np.argmax(np.linalg.norm(p - p.mean(0), axis=1)))
    j = int(np.argmax(np.linalg.norm(p - p[i], axis=1)))
    c = np.stack([p[i], p[j]])
    for _ in range(50):
        lab = np.argmin(np.linalg.norm(p[:, None] - c[None], axis=2), axis=1)
        c = np.stack([p[lab == k].mean(0) for k in range(2)])
    return lab


def fit_link_capsules(m: mujoco.MjModel, body: str) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Capsules (from, to, radius in the body frame) that enclose every vertex of
    ``body`` 's collision meshes (its mesh geoms in group 3): one, or two over a 2-means
    split of the vertices when that halves the enclosed volume enough
    (:data:`TWO_CAPSULE_VOLUME`). Enclosing, like the hand's box: a little larger than the
    mesh, never smaller."""
    b = m.body(body).id
    pts = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] != b or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        if m.geom_group[g] != 3:
            continue
        mesh = m.geom_dataid[g]
        adr, n = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.geom_quat[g])
        pts.append(m.mesh_vert[adr : adr + n] @ rot.reshape(3, 3).T + m.geom_pos[g])
    if not pts:
        raise ValueError(f"body {body!r} has no collision mesh (mesh geom in group 3)")
    p = np.concatenate(pts).astype(np.float64)
    one = _best_capsule(p)
    lab = _two_means(p)
    two = [_best_capsule(p[lab == k]) for k in range(2)]
    caps = two if sum(c[3] for c in two) <= TWO_CAPSULE_VOLUME * one[3] else [one]
    return [(a, z, r) for a, z, r, _ in caps]


def _add_link_capsules(r: RobotSpec) -> None:
    """Adds the enclosing capsules of every arm link as collision geoms (group 3) that
    touch the table, objects and fixtures only (contype ARM_COLLIDE, conaffinity 0)."""
    m = r.spec.compile()
    for body in ARM_BODIES:
        for k, (a, z, rad) in enumerate(fit_link_capsules(m, body)):
            r.spec.body(body).add_geom(
                name=f"{body}_capsule{k}",
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=[*a, *z],
                size=[rad, 0.0, 0.0],
                group=3,
                contype=ARM_COLLIDE,
                conaffinity=0,
                mass=0.0,  # density from the link's explicit inertial: none added
            )


def _add_eef_site_and_wrist_camera(r: RobotSpec) -> None:
    """Puts ``eef`` at the fingertip centre and ``wrist`` on the hand, both oriented from
    the compiled geometry so the two variants share one convention."""
    m = r.spec.compile()
    d = mujoco.MjData(m)
    for j, v in zip(ARM_JOINTS, HOME_QPOS, strict=True):
        d.qpos[m.joint(j).qposadr[0]] = v
    mujoco.mj_kinematics(m, d)
    hand = m.body(r.hand_body).id
    hand_pos, hand_mat = d.xpos[hand], d.xmat[hand].reshape(3, 3)
    approach = hand_mat[:, 2]  # the hand's z axis points out between the fingers
    closing = d.xaxis[m.joint(r.finger_joints[0]).id]  # first finger opens along +axis
    y_axis = closing - approach * (closing @ approach)
    y_axis /= np.linalg.norm(y_axis)
    x_axis = np.cross(y_axis, approach)
    rot_world = np.stack([x_axis, y_axis, approach], axis=1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (hand_mat.T @ rot_world).reshape(-1))
    depth = (d.geom_xpos[m.geom(r.pad_geom).id] - hand_pos) @ approach
    pos = np.array([0.0, 0.0, depth])
    body = r.spec.body(r.hand_body)
    body.add_site(name="eef", pos=pos, quat=quat, size=[0.005] * 3, group=4)
    # Wrist camera 5 cm off the gripper axis (perpendicular to the closing axis, as
    # robosuite's eye_in_hand), looking along the approach axis tilted back toward it
    # so the fingertips sit at the bottom of the image. MuJoCo cameras look along -z.
    tilt = np.deg2rad(WRIST_TILT_DEG)
    forward = np.cos(tilt) * approach - np.sin(tilt) * x_axis
    up = x_axis - forward * (x_axis @ forward)
    up /= np.linalg.norm(up)
    cam_rot = np.stack([np.cross(up, -forward), up, -forward], axis=1)
    cam_quat = np.zeros(4)
    mujoco.mju_mat2Quat(cam_quat, (hand_mat.T @ cam_rot).reshape(-1))
    cam_pos = hand_mat.T @ (WRIST_OFFSET * x_axis)
    body.add_camera(name="wrist", pos=cam_pos, quat=cam_quat, fovy=WRIST_FOVY)
