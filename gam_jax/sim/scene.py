"""The tabletop scene shared by every task: one ``mujoco.MjModel`` for the whole suite.

Every task uses the same scene (as LIBERO-Goal does): a table with five graspable objects
of different shapes and colours, a plate, a basket, a target region marker and a
cabinet with a drawer. A task picks its instruction, initial layout and success
predicate; the objects it does not name are its distractors. One model means one
compiled simulator for any mix of tasks in a batch.

World frame: x away from the robot, y to its left, z up; the table top is z = 0 and the
robot base sits at ``ROBOT_BASE``. The fixtures (plate, basket, region, cabinet) are
mocap bodies so each world can place them differently.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import mujoco
import numpy as np

from gam_jax.sim import robots

ROBOT_BASE = (0.0, 0.0, 0.1)
TABLE_HALF = (0.45, 0.6, 0.025)  # box half-extents, top face at z = 0
TABLE_CENTER_X = 0.45
FLOOR_Z = -0.75
HOME_EEF = (0.45, 0.0, 0.22)  # where the home keyframe puts the fingertips

# name -> (geom type, size (MuJoCo convention), rgba, mass kg). The names are what the
# instructions say, so the colours here are part of the task definitions.
OBJECTS: dict[str, tuple[str, tuple[float, ...], tuple[float, ...], float]] = {
    "red_cube": ("box", (0.02, 0.02, 0.02), (0.85, 0.12, 0.1, 1), 0.06),
    "green_cube": ("box", (0.02, 0.02, 0.02), (0.15, 0.7, 0.2, 1), 0.06),
    "blue_cube": ("box", (0.02, 0.02, 0.02), (0.12, 0.3, 0.85, 1), 0.06),
    "yellow_can": ("cylinder", (0.024, 0.02), (0.95, 0.8, 0.1, 1), 0.06),
    "purple_block": ("box", (0.016, 0.04, 0.018), (0.55, 0.2, 0.7, 1), 0.06),
}
OBJECT_NAMES = tuple(OBJECTS)
PLATE_RADIUS, PLATE_HALF_H = 0.075, 0.006
BASKET_INNER, BASKET_WALL_H, BASKET_WALL_T = 0.075, 0.03, 0.006  # half-sizes
REGION_HALF = 0.06
# Cabinet (mocap) and drawer: the drawer slides toward the robot (-x) on joint "drawer".
CABINET_HALF = (0.10, 0.11, 0.07)
DRAWER_TRAVEL = 0.16
HANDLE_OUT, HANDLE_HALF_T, HANDLE_HALF_H = 0.06, 0.006, 0.014  # fin pull on the drawer
HANDLE_Z = 0.06  # above the drawer body origin (table level)
HANDLE_GRASP_IN = 0.015  # grasp point, from the fin tip toward the face
FIXTURES = ("plate", "basket", "region", "cabinet")

# Background appearance variants for the texture/colour perturbation axis: the
# nominal table texture is index 0. (rgb1, rgb2, builtin, mark)
TABLE_TEXTURES = (
    ((0.55, 0.42, 0.3), (0.45, 0.33, 0.22), "flat", "random"),
    ((0.75, 0.75, 0.72), (0.6, 0.6, 0.58), "checker", "none"),
    ((0.3, 0.3, 0.32), (0.2, 0.2, 0.22), "gradient", "none"),
    ((0.55, 0.6, 0.45), (0.35, 0.4, 0.3), "checker", "edge"),
    ((0.7, 0.5, 0.45), (0.5, 0.3, 0.3), "flat", "random"),
    ((0.25, 0.35, 0.55), (0.15, 0.2, 0.35), "checker", "random"),
)
WALL_TEXTURES = (
    ((0.78, 0.8, 0.82), (0.7, 0.72, 0.74), "flat", "random"),
    ((0.6, 0.7, 0.8), (0.4, 0.5, 0.6), "gradient", "none"),
    ((0.8, 0.72, 0.6), (0.6, 0.5, 0.4), "checker", "none"),
    ((0.35, 0.4, 0.35), (0.25, 0.3, 0.25), "flat", "random"),
    ((0.85, 0.85, 0.85), (0.3, 0.3, 0.3), "checker", "edge"),
    ((0.5, 0.35, 0.45), (0.3, 0.2, 0.3), "gradient", "none"),
)
# External camera ("agentview"-like: across the table, looking back at the robot).
EXTERNAL_POS = (1.15, 0.12, 0.78)
EXTERNAL_LOOKAT = (0.42, 0.12, 0.04)
EXTERNAL_FOVY = 55.0
CAMERAS = ("external", "wrist")  # view 0, view 1
# Directional lights: name -> (pos, dir, diffuse, ambient, specular). Model lights (the
# headlight is off) so the lighting perturbation can change them per world.
LIGHT_SPECS = {
    "key": ([0.6, -0.4, 1.6], [-0.15, 0.25, -1], [0.7] * 3, [0.25] * 3, [0.2] * 3),
    "fill": ([1.4, 0.6, 1.0], [-0.7, -0.4, -0.6], [0.3] * 3, [0.0] * 3, [0.0] * 3),
}
LIGHTS = tuple(LIGHT_SPECS)


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Physics options of the scene.

    robot: "robosuite" (default; works offline after pip install) or "menagerie".
    timestep: physics step in seconds; the controller runs every ``substeps`` of them.
    iterations, ls_iterations: constraint solver iterations (grasps hold better at
      10/20 than at Menagerie's 5/8).
    """

    robot: str = "robosuite"
    menagerie_path: str | None = None
    timestep: float = 0.005
    iterations: int = 10
    ls_iterations: int = 20

    def __post_init__(self):
        if self.robot not in ("robosuite", "menagerie"):
            raise ValueError(
                f"SceneConfig.robot must be 'robosuite' or 'menagerie', got {self.robot!r}"
            )
        if not 0 < self.timestep <= 0.01:
            raise ValueError(f"SceneConfig.timestep must be in (0, 0.01] s, got {self.timestep}")
        for f in ("iterations", "ls_iterations"):
            if getattr(self, f) < 1:
                raise ValueError(f"SceneConfig.{f} must be >= 1, got {getattr(self, f)}")


@dataclasses.dataclass(frozen=True)
class Scene:
    """The compiled model plus the indices the JAX code addresses (numpy ints)."""

    model: mujoco.MjModel
    robot: robots.RobotSpec
    config: SceneConfig

    def _id(self, kind, name) -> int:
        i = mujoco.mj_name2id(self.model, kind, name)
        if i < 0:
            raise KeyError(f"scene has no {kind.name} named {name!r}")
        return i

    @cached_property
    def arm_qpos(self) -> np.ndarray:
        return np.array([self.model.joint(j).qposadr[0] for j in robots.ARM_JOINTS])

    @cached_property
    def arm_dof(self) -> np.ndarray:
        return np.array([self.model.joint(j).dofadr[0] for j in robots.ARM_JOINTS])

    @cached_property
    def arm_joint_ids(self) -> np.ndarray:
        return np.array([self.model.joint(j).id for j in robots.ARM_JOINTS])

    @cached_property
    def finger_qpos(self) -> np.ndarray:
        return np.array([self.model.joint(j).qposadr[0] for j in self.robot.finger_joints])

    @cached_property
    def finger_dof(self) -> np.ndarray:
        return np.array([self.model.joint(j).dofadr[0] for j in self.robot.finger_joints])

    @cached_property
    def arm_ctrl(self) -> np.ndarray:
        return np.array([self.model.actuator(a).id for a in self.robot.arm_actuators])

    @cached_property
    def gripper_ctrl(self) -> np.ndarray:
        return np.array([self.model.actuator(a).id for a in self.robot.gripper_actuators])

    @cached_property
    def object_body(self) -> np.ndarray:
        return np.array([self.model.body(n).id for n in OBJECT_NAMES])

    @cached_property
    def object_qpos(self) -> np.ndarray:
        """(n_objects,) qpos address of each object's free joint (7 values from there)."""
        return np.array([self.model.joint(n).qposadr[0] for n in OBJECT_NAMES])

    @cached_property
    def object_dof(self) -> np.ndarray:
        return np.array([self.model.joint(n).dofadr[0] for n in OBJECT_NAMES])

    @cached_property
    def fixture_mocap(self) -> np.ndarray:
        return np.array([self.model.body_mocapid[self.model.body(n).id] for n in FIXTURES])

    @cached_property
    def drawer_qpos(self) -> int:
        return int(self.model.joint("drawer").qposadr[0])

    @cached_property
    def drawer_dof(self) -> int:
        return int(self.model.joint("drawer").dofadr[0])

    @cached_property
    def eef_site(self) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_SITE, "eef")

    @cached_property
    def camera_ids(self) -> np.ndarray:
        return np.array([self._id(mujoco.mjtObj.mjOBJ_CAMERA, c) for c in CAMERAS])

    @cached_property
    def light_ids(self) -> np.ndarray:
        return np.array([self._id(mujoco.mjtObj.mjOBJ_LIGHT, n) for n in LIGHTS])

    @cached_property
    def table_material(self) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_MATERIAL, "table")

    @cached_property
    def wall_material(self) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_MATERIAL, "wall")

    @cached_property
    def table_textures(self) -> np.ndarray:
        return np.array(
            [
                self._id(mujoco.mjtObj.mjOBJ_TEXTURE, f"table_{i}")
                for i in range(len(TABLE_TEXTURES))
            ]
        )

    @cached_property
    def wall_textures(self) -> np.ndarray:
        return np.array(
            [self._id(mujoco.mjtObj.mjOBJ_TEXTURE, f"wall_{i}") for i in range(len(WALL_TEXTURES))]
        )

    @cached_property
    def home_qpos(self) -> np.ndarray:
        return np.array(self.model.key_qpos[0])

    @cached_property
    def home_ctrl(self) -> np.ndarray:
        return np.array(self.model.key_ctrl[0])


def _add_textures(spec: mujoco.MjSpec, prefix: str, variants, size: int = 64) -> None:
    for i, (rgb1, rgb2, builtin, mark) in enumerate(variants):
        spec.add_texture(
            name=f"{prefix}_{i}",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=getattr(mujoco.mjtBuiltin, f"mjBUILTIN_{builtin.upper()}"),
            mark=getattr(mujoco.mjtMark, f"mjMARK_{mark.upper()}"),
            rgb1=rgb1,
            rgb2=rgb2,
            markrgb=(0.9, 0.9, 0.9) if mark == "edge" else rgb2,
            random=0.2 if mark == "random" else 0.0,
            width=size,
            height=size,
        )


def _lookat_quat(pos, target) -> np.ndarray:
    """Quaternion of a MuJoCo camera at ``pos`` looking at ``target`` with world z up."""
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([right, up, -fwd], axis=1).reshape(-1))
    return quat


def _add_box(body, name, half, pos, material=None, rgba=None, collide=True, group=2):
    g = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=half, pos=pos, group=group)
    if material:
        g.material = material
    if rgba is not None:
        g.rgba = rgba
    if collide:
        g.contype, g.conaffinity = robots.COLLIDE, robots.ENV_CONAFFINITY
    else:
        g.contype, g.conaffinity = 0, 0
    return g


def _build_fixtures(spec: mujoco.MjSpec) -> None:
    wb = spec.worldbody
    plate = wb.add_body(name="plate", mocap=True, pos=[0.6, -0.25, 0])
    plate.add_geom(
        name="plate",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[PLATE_RADIUS, PLATE_HALF_H, 0],
        pos=[0, 0, PLATE_HALF_H],
        rgba=[0.95, 0.95, 0.92, 1],
        group=2,
        contype=robots.COLLIDE,
        conaffinity=robots.ENV_CONAFFINITY,
    )
    basket = wb.add_body(name="basket", mocap=True, pos=[0.6, 0.0, 0])
    t, h, w = BASKET_WALL_T, BASKET_WALL_H, BASKET_INNER
    brown = [0.6, 0.42, 0.25, 1]
    _add_box(basket, "basket_bottom", [w + 2 * t, w + 2 * t, t / 2], [0, 0, t / 2], rgba=brown)
    for k, (dx, dy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1))):
        half = [t, w + 2 * t, h] if dx else [w + 2 * t, t, h]
        _add_box(basket, f"basket_wall{k}", half, [dx * (w + t), dy * (w + t), h], rgba=brown)
    region = wb.add_body(name="region", mocap=True, pos=[0.6, 0.2, 0])
    _add_box(
        region,
        "region",
        [REGION_HALF, REGION_HALF, 0.0008],
        [0, 0, 0.0008],
        rgba=[0.95, 0.45, 0.6, 1],
        collide=False,
    )
    # Cabinet shell (open at -x) with a drawer sliding out toward the robot.
    cab = wb.add_body(name="cabinet", mocap=True, pos=[0.6, 0.4, 0])
    cx, cy, cz = CABINET_HALF
    wood = [0.45, 0.3, 0.2, 1]
    t = 0.008
    _add_box(cab, "cab_top", [cx, cy, t], [0, 0, 2 * cz - t], rgba=wood)
    _add_box(cab, "cab_back", [t, cy, cz], [cx - t, 0, cz], rgba=wood)
    _add_box(cab, "cab_left", [cx, t, cz], [0, cy - t, cz], rgba=wood)
    _add_box(cab, "cab_right", [cx, t, cz], [0, -cy + t, cz], rgba=wood)
    drawer = cab.add_body(name="drawer", pos=[0, 0, 0.003])  # clear of the table top
    drawer.add_joint(
        name="drawer",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[-1, 0, 0],
        range=[0, DRAWER_TRAVEL],
        damping=5.0,
        armature=0.05,
        frictionloss=0.5,
    )
    dx, dy, dz = cx - 2 * t, cy - 2 * t, cz - 2 * t
    light_wood = [0.7, 0.52, 0.35, 1]
    _add_box(drawer, "drawer_bottom", [dx, dy, t / 2], [0, 0, t / 2], rgba=light_wood)
    _add_box(drawer, "drawer_front", [t, dy, dz], [-dx, 0, dz], rgba=light_wood)
    _add_box(drawer, "drawer_back", [t / 2, dy, dz * 0.7], [dx, 0, dz * 0.7], rgba=light_wood)
    _add_box(drawer, "drawer_left", [dx, t / 2, dz * 0.7], [0, dy, dz * 0.7], rgba=light_wood)
    _add_box(drawer, "drawer_right", [dx, t / 2, dz * 0.7], [0, -dy, dz * 0.7], rgba=light_wood)
    # A fin pull: a thin plate standing out of the front, grasped from above with the
    # fingers closing across it. The site marks the grasp point near its tip.
    face = -dx - t
    grey = [0.75, 0.75, 0.78, 1]
    _add_box(
        drawer,
        "drawer_handle",
        [HANDLE_OUT / 2, HANDLE_HALF_T, HANDLE_HALF_H],
        [face - HANDLE_OUT / 2, 0, HANDLE_Z],
        rgba=grey,
    )
    drawer.add_site(
        name="drawer_handle",
        pos=[face - HANDLE_OUT + HANDLE_GRASP_IN, 0, HANDLE_Z],
        size=[0.005] * 3,
        group=4,
    )


def _build_objects(spec: mujoco.MjSpec) -> None:
    for i, (name, (kind, size, rgba, mass)) in enumerate(OBJECTS.items()):
        body = spec.worldbody.add_body(name=name, pos=[0.4, -0.2 + 0.1 * i, 0.05])
        body.add_freejoint(name=name)
        body.add_geom(
            name=name,
            type=getattr(mujoco.mjtGeom, f"mjGEOM_{kind.upper()}"),
            size=list(size) + [0.0] * (3 - len(size)),
            rgba=rgba,
            mass=mass,
            friction=[1.0, 0.01, 0.001],
            condim=4,  # torsional friction keeps grasped objects from spinning
            group=2,
            contype=robots.COLLIDE,
            conaffinity=robots.ENV_CONAFFINITY,  # the arm link capsules touch these too
        )


def build(config: SceneConfig | None = None) -> Scene:
    """Compiles the scene for ``config`` (default: robosuite Panda)."""
    config = config or SceneConfig()
    robot = robots.load(config.robot, config.menagerie_path)
    spec = robot.spec
    spec.modelname = f"gam_tabletop_{config.robot}"
    root = spec.worldbody.first_body()
    root.pos = list(ROBOT_BASE)

    opt = spec.option
    opt.timestep = config.timestep
    opt.iterations = config.iterations
    opt.ls_iterations = config.ls_iterations
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    spec.visual.headlight.active = 0  # lights are model lights, so they can be perturbed
    spec.visual.map.znear = 0.01
    spec.stat.extent = 2.0
    spec.stat.center = [0.4, 0.0, 0.2]

    _add_textures(spec, "table", TABLE_TEXTURES)
    _add_textures(spec, "wall", WALL_TEXTURES)
    spec.add_material(name="table", textures=["", "table_0"], texrepeat=[4, 4], specular=0.2)
    spec.add_material(name="wall", textures=["", "wall_0"], texrepeat=[3, 3], specular=0.0)
    spec.add_material(name="floor", rgba=[0.35, 0.35, 0.37, 1], specular=0.0)

    wb = spec.worldbody
    table = wb.add_body(name="table", pos=[TABLE_CENTER_X, 0, -TABLE_HALF[2]])
    _add_box(table, "table", list(TABLE_HALF), [0, 0, 0], material="table")
    _add_box(wb, "floor", [3, 3, 0.01], [0, 0, FLOOR_Z - 0.01], material="floor", collide=False)
    _add_box(wb, "wall", [0.01, 2.0, 1.0], [-0.7, 0, FLOOR_Z + 1.0], material="wall", collide=False)
    _add_box(
        wb,
        "pedestal",
        [0.12, 0.12, (ROBOT_BASE[2] - FLOOR_Z) / 2],
        [ROBOT_BASE[0] - 0.02, 0, (ROBOT_BASE[2] + FLOOR_Z) / 2],
        rgba=[0.2, 0.2, 0.22, 1],
        collide=False,
    )

    for name, (pos, direction, diffuse, ambient, specular) in LIGHT_SPECS.items():
        wb.add_light(
            name=name,
            pos=pos,
            dir=direction,
            diffuse=diffuse,
            ambient=ambient,
            specular=specular,
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            castshadow=False,
        )
    wb.add_camera(
        name="external",
        pos=list(EXTERNAL_POS),
        quat=_lookat_quat(EXTERNAL_POS, EXTERNAL_LOOKAT),
        fovy=EXTERNAL_FOVY,
    )

    _build_fixtures(spec)
    _build_objects(spec)

    model = spec.compile()
    names = tuple(model.camera(i).name for i in range(model.ncam))
    if names != CAMERAS:  # world cameras compile first, so the external one is view 0
        raise AssertionError(f"camera order {names}, expected {CAMERAS}")
    scene = Scene(model=model, robot=robot, config=config)
    _add_home_key(spec, scene)
    _tune_servos(spec, Scene(model=spec.compile(), robot=robot, config=config))
    model = spec.compile()
    return Scene(model=model, robot=robot, config=config)


SERVO_OMEGA = 40.0  # rad/s natural frequency of every arm joint servo at home
SERVO_ZETA = 1.0  # critical damping


def _tune_servos(spec: mujoco.MjSpec, scene: Scene) -> None:
    """Sets each arm servo's stiffness and damping from the joint-space inertia at home
    (diagonal of M plus armature): natural frequency SERVO_OMEGA, damping ratio
    SERVO_ZETA, counting the joint's own damping. With the stock gains the heavy
    robosuite links ring for ~0.2 s after every command (damping ratio ~0.2)."""
    m = scene.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    for act, dof, jid in zip(
        scene.robot.arm_actuators, scene.arm_dof, scene.arm_joint_ids, strict=True
    ):
        inertia = M[dof, dof]  # includes armature
        kp = inertia * SERVO_OMEGA**2
        kv = max(0.0, 2 * SERVO_ZETA * SERVO_OMEGA * inertia - m.dof_damping[dof])
        a = spec.actuator(act)
        a.gainprm[0] = kp
        a.biasprm[1] = -kp
        a.biasprm[2] = -kv
        del jid


def _add_home_key(spec: mujoco.MjSpec, scene: Scene) -> None:
    """A ``home`` keyframe: fingertips at HOME_EEF pointing down, fingers closing along
    world y, gripper open; solved by damped least squares on the compiled model."""
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[scene.arm_qpos] = robots.HOME_QPOS
    target_rot = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # x, y, z=approach
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(200):
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        pos = d.site_xpos[scene.eef_site]
        rot = d.site_xmat[scene.eef_site].reshape(3, 3)
        err_rot = np.zeros(3)
        q_err = np.zeros(4)
        mujoco.mju_mat2Quat(q_err, (target_rot @ rot.T).reshape(-1))
        mujoco.mju_quat2Vel(err_rot, q_err, 1.0)
        err = np.concatenate([np.asarray(HOME_EEF) - pos, err_rot])
        if np.abs(err).max() < 1e-6:
            break
        mujoco.mj_jacSite(m, d, jacp, jacr, scene.eef_site)
        jac = np.concatenate([jacp, jacr])[:, scene.arm_dof]
        dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), err)
        d.qpos[scene.arm_qpos] += dq
    else:
        raise RuntimeError(f"home keyframe IK did not converge (error {np.abs(err).max():.2e})")
    qpos = np.array(d.qpos)
    for adr, sign in zip(scene.finger_qpos, scene.robot.finger_qpos_sign, strict=True):
        qpos[adr] = sign * robots.FINGER_OPEN
    ctrl = np.zeros(m.nu)
    ctrl[scene.arm_ctrl] = qpos[scene.arm_qpos]
    ctrl[scene.gripper_ctrl] = scene.robot.gripper_ctrl_open
    spec.add_key(name="home", qpos=qpos, ctrl=ctrl)
