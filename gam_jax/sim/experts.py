"""Vectorised scripted experts: a waypoint state machine per task on privileged state.

Each task's expert is a program of phases (data, not code, so one jitted function runs
every task in a batch). A phase names a reference point (an object, a fixture, the
drawer handle, the hand position when the phase began, or a pushing point), an offset,
the gripper command, a speed limit, a yaw rule and an exit test; the expert moves the
fingertips toward the phase's target and advances when the test passes (or the phase
times out). A phase that carries an object names it (``held``): if the object is more
than ``LOST_DIST`` from the fingertips there (a missed grasp, a drop), the expert goes
back ``retry`` phases to pick it up again, so execution errors (noise injection) give
demonstrations of recovering, not of carrying nothing to the target. Actions follow
:mod:`gam_jax.sim.controller`'s convention.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from gam_jax.sim import rotations
from gam_jax.sim.controller import ControlConfig, rotation_action
from gam_jax.sim.state import Privileged
from gam_jax.sim.tasks import (
    BASKET,
    BLOCK,
    BLUE,
    CAN,
    GREEN,
    PLATE,
    RED,
    REGION,
    TASK_NAMES,
    TASKS,
)

N_OBJ, N_FIX = 5, 4
# Reference points (rows of the candidate table built per step).
REF_FIX = N_OBJ  # + fixture index
REF_HANDLE = N_OBJ + N_FIX
REF_START = REF_HANDLE + 1
REF_PULL = REF_HANDLE + 2  # ahead of the handle along the opening direction
REF_PUSH_BEHIND = REF_HANDLE + 3  # behind the pushed object, away from its target
REF_PUSH = REF_HANDLE + 4  # the pushing point, a little past the contact
REF_FIN_FRONT = REF_HANDLE + 5  # in front of the drawer handle tip (to push it shut)
REF_FIN_PUSH = REF_HANDLE + 6  # past the handle tip, into the cabinet
N_REF = REF_HANDLE + 7
# Yaw rules.
YAW_KEEP, YAW_NOMINAL, YAW_CABINET = 0, 1, 2
YAW_PUSH = 3  # the hand's long (closing) axis along the push: narrow sideways
YAW_OBJ = 4  # + object index
# Exit tests.
UNTIL_REACH, UNTIL_OPEN, UNTIL_CLOSED, UNTIL_PUSHED = range(4)

# Finger yaw periods per object (cubes: any face; block: across its short side; the can
# is grasped at the nominal yaw).
_YAW_PERIOD = np.array([np.pi / 2] * 3 + [2 * np.pi, np.pi])
_YAW_SHIFT = np.array([0.0, 0.0, 0.0, 0.0, np.pi / 2])
_R_DOWN = np.diag([1.0, -1.0, -1.0])  # eef frame at yaw 0: x fwd, y right, z down
PUSH_CLEARANCE = 0.03
PUSH_ADVANCE, PUSH_LATERAL_TOL = 0.03, 0.012  # metres
FINGER_HALF_THICK = 0.011  # closed fingers, along the push direction
OPEN_GOAL, CLOSED_GOAL = 0.14, 0.003
# Fraction of the remaining error asked for per step: the servos reach a command in about
# one control step, so a full correction would overshoot.
POS_GAIN, ROT_GAIN, MAX_ROT = 0.6, 0.5, 0.6
CARRY_SPEED = 0.45  # of pos_scale per step while holding an object (~0.45 m/s)
# An object held is within ~1 cm of the fingertip point (grasped 2-4 mm above its centre);
# 4 cm (a cube's side) away, it is not in the hand.
LOST_DIST = 0.04


class Phase(NamedTuple):
    ref: int
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    grip: int = 0
    speed: float = 0.5
    tol: float = 0.01
    wait: int = 0
    yaw: int = YAW_KEEP
    until: int = UNTIL_REACH
    timeout: int = 60
    held: int = -1  # object that must stay in the hand during this phase (-1: none)
    retry: int = 0  # phases to go back when it is not (to the pick's approach)


def _pick(obj: int, dz: float) -> list[Phase]:
    y = YAW_NOMINAL if obj == CAN else YAW_OBJ + obj  # a can grasps at any yaw
    return [
        Phase(obj, (0, 0, 0.10), 0, 0.6, 0.02, yaw=y),
        Phase(obj, (0, 0, dz + 0.03), 0, 0.4, 0.008, yaw=y),
        Phase(obj, (0, 0, dz), 0, 0.2, 0.005, yaw=y, timeout=40),
        Phase(REF_START, (0, 0, 0), 1, 0.2, 1.0, wait=8),
        Phase(REF_START, (0, 0, 0.12), 1, 0.4, 0.02, held=obj, retry=4),
    ]


def _place(obj: int, ref: int, x: float, y: float, z: float) -> list[Phase]:
    """Carries ``obj`` (picked by the :func:`_pick` just before) to ``ref`` + offset."""
    return [
        Phase(ref, (x, y, z + 0.08), 1, CARRY_SPEED, 0.015, held=obj, retry=5),
        Phase(ref, (x, y, z), 1, 0.3, 0.006, timeout=40, held=obj, retry=6),
        Phase(REF_START, (0, 0, 0), 0, 0.2, 1.0, wait=6),
        Phase(REF_START, (0, 0, 0.10), 0, 0.5, 0.02),
    ]


# Grasp heights above the object centre: the hand's collision box starts 2.2 cm above the
# fingertip pads and spans 20 cm along the closing axis, so grasping a little high keeps
# it clear of neighbouring 4 cm objects.
_CUBE, _CAN_DZ, _BLOCK_DZ = 0.004, 0.004, 0.002
_PLATE_Z = {RED: 0.044, GREEN: 0.044, BLUE: 0.044, CAN: 0.044, BLOCK: 0.040}
_BASKET_Z = 0.09
_FIX = {PLATE: REF_FIX + PLATE, BASKET: REF_FIX + BASKET}

PROGRAMS: dict[str, list[Phase]] = {
    "red_cube_on_plate": _pick(RED, _CUBE) + _place(RED, _FIX[PLATE], 0, 0, _PLATE_Z[RED]),
    "can_on_plate": _pick(CAN, _CAN_DZ) + _place(CAN, _FIX[PLATE], 0, 0, _PLATE_Z[CAN]),
    "block_on_plate": _pick(BLOCK, _BLOCK_DZ) + _place(BLOCK, _FIX[PLATE], 0, 0, _PLATE_Z[BLOCK]),
    "stack_green_on_blue": _pick(GREEN, _CUBE) + _place(GREEN, BLUE, 0, 0, 0.050),
    "blue_cube_in_basket": _pick(BLUE, _CUBE) + _place(BLUE, _FIX[BASKET], 0, 0, _BASKET_Z),
    "two_cubes_in_basket": (
        _pick(RED, _CUBE)
        + _place(RED, _FIX[BASKET], 0, -0.035, _BASKET_Z)
        + _pick(GREEN, _CUBE)
        + _place(GREEN, _FIX[BASKET], 0, 0.035, _BASKET_Z)
    ),
    "block_to_region": [
        Phase(REF_PUSH_BEHIND, (0, 0, 0.08), 1, 0.6, 0.015, yaw=YAW_PUSH),
        Phase(REF_PUSH_BEHIND, (0, 0, 0.004), 1, 0.3, 0.006, yaw=YAW_PUSH),
        Phase(
            REF_PUSH, (0, 0, 0.004), 1, 0.15, 0.02, yaw=YAW_PUSH, until=UNTIL_PUSHED, timeout=150
        ),
        Phase(REF_START, (0, 0, 0.10), 1, 0.4, 0.02),
    ],
    "open_drawer": [
        Phase(REF_HANDLE, (0, 0, 0.10), 0, 0.6, 0.015, yaw=YAW_CABINET),
        Phase(REF_HANDLE, (0, 0, 0), 0, 0.25, 0.005, yaw=YAW_CABINET, timeout=40),
        Phase(REF_START, (0, 0, 0), 1, 0.2, 1.0, wait=8),
        Phase(REF_PULL, (0, 0, 0), 1, 0.15, 0.001, until=UNTIL_OPEN, timeout=150),
        Phase(REF_START, (0, 0, 0), 0, 0.2, 1.0, wait=6),
        Phase(REF_START, (0, 0, 0.10), 0, 0.5, 0.02),
    ],
    "close_drawer": [
        Phase(REF_FIN_FRONT, (0, 0, 0.08), 1, 0.6, 0.015, yaw=YAW_CABINET),
        Phase(REF_FIN_FRONT, (0, 0, 0), 1, 0.3, 0.006, yaw=YAW_CABINET, timeout=40),
        Phase(REF_FIN_PUSH, (0, 0, 0), 1, 0.25, 0.001, until=UNTIL_CLOSED, timeout=100),
        Phase(REF_START, (0, 0, 0.10), 1, 0.5, 0.02),
    ],
    "lift_can": _pick(CAN, _CAN_DZ)
    + [Phase(REF_START, (0, 0, 0), 1, 0.2, 0.0, wait=10**6, held=CAN, retry=5)],
}
MISSING = sorted(set(TASK_NAMES) - set(PROGRAMS))
if MISSING:
    raise AssertionError(f"tasks without an expert program: {MISSING}")


def _hold(grip: int) -> Phase:
    return Phase(REF_START, (0, 0, 0), grip, 0.2, 0.0, wait=10**6, timeout=10**6)


def _table() -> dict[str, np.ndarray]:
    progs = []
    for name in TASK_NAMES:
        prog = list(PROGRAMS[name])
        prog.append(_hold(prog[-1].grip))  # stay put once done
        progs.append(prog)
    n = max(len(p) for p in progs)
    progs = [p + [p[-1]] * (n - len(p)) for p in progs]
    cols = {f: np.array([[getattr(ph, f) for ph in p] for p in progs]) for f in Phase._fields}
    cols["offset"] = cols["offset"].astype(np.float32)
    cols["length"] = np.array([len(PROGRAMS[nm]) for nm in TASK_NAMES])
    return cols


TABLE = _table()
PUSH_PAIR = np.array([TASKS[n].push if TASKS[n].push else (BLOCK, REGION) for n in TASK_NAMES])


class ExpertMemory(NamedTuple):
    """Per-world expert state: phase index, steps in phase, hand position at phase
    start (3,), current goal yaw."""

    phase: jnp.ndarray
    t: jnp.ndarray
    start: jnp.ndarray
    yaw: jnp.ndarray


def init_memory(p: Privileged) -> ExpertMemory:
    """Memory for one world at the start of an episode."""
    return ExpertMemory(
        phase=jnp.zeros((), jnp.int32),
        t=jnp.zeros((), jnp.int32),
        start=p.eef_pos,
        yaw=jnp.zeros((), p.eef_pos.dtype),
    )


def _support(mat: jnp.ndarray, half: jnp.ndarray, direction: jnp.ndarray) -> jnp.ndarray:
    """Extent of a box (rotation (3, 3), half sizes (3,)) along a unit direction."""
    return jnp.sum(jnp.abs(mat.T @ direction) * half)


def _candidates(p: Privileged, mem: ExpertMemory, task: jnp.ndarray) -> jnp.ndarray:
    from gam_jax.sim.scene import OBJECTS

    pobj, pfix = jnp.asarray(PUSH_PAIR)[task, 0], jnp.asarray(PUSH_PAIR)[task, 1]
    obj = p.obj_pos[pobj]
    d = p.fix_pos[pfix] - obj
    d = d.at[2].set(0.0)
    d = d / jnp.maximum(jnp.linalg.norm(d), 1e-6)
    halves = jnp.asarray(
        [
            list(s) + [0.0] * (3 - len(s)) if k == "box" else [s[0], s[0], s[1]]
            for k, s, _, _ in OBJECTS.values()
        ]
    )
    support = _support(p.obj_mat[pobj], halves[pobj], d)
    contact = support + FINGER_HALF_THICK + 0.002
    behind = obj - d * (contact + PUSH_CLEARANCE)
    # Advance only while the fingers are in line with the object's centre: an
    # off-centre push turns and slides the object off the line to its target.
    at = obj - d * contact
    off = (p.eef_pos - at).at[2].set(0.0)
    lateral = jnp.linalg.norm(off - d * (off @ d))
    advance = PUSH_ADVANCE * jnp.clip(1.0 - lateral / PUSH_LATERAL_TOL, 0.0, 1.0)
    push = at + d * advance
    axis = p.drawer_axis
    fin_front = p.handle + axis * (0.015 + FINGER_HALF_THICK + 0.015)
    fin_push = p.handle - axis * 0.03
    rows = [
        p.obj_pos,
        p.fix_pos,
        p.handle[None],
        mem.start[None],
        (p.handle + axis * 0.05)[None],
        behind[None],
        push[None],
        fin_front[None],
        fin_push[None],
    ]
    return jnp.concatenate(rows, 0)


def act(cfg: ControlConfig, p: Privileged, mem: ExpertMemory) -> tuple[jnp.ndarray, ExpertMemory]:
    """(7,) expert action for one world and its updated memory."""
    task = p.task
    pobj, pfix = jnp.asarray(PUSH_PAIR)[task, 0], jnp.asarray(PUSH_PAIR)[task, 1]
    ph = {k: jnp.asarray(v)[task, mem.phase] for k, v in TABLE.items() if k != "length"}
    cands = _candidates(p, mem, task)
    base = cands[ph["ref"]]
    off = ph["offset"]
    is_fix = (ph["ref"] >= REF_FIX) & (ph["ref"] < REF_FIX + N_FIX)
    fyaw = p.fix_yaw[jnp.clip(ph["ref"] - REF_FIX, 0, N_FIX - 1)]
    c, s = jnp.cos(fyaw), jnp.sin(fyaw)
    off_rot = jnp.stack([c * off[0] - s * off[1], s * off[0] + c * off[1], off[2]])
    target = base + jnp.where(is_fix, off_rot, off)

    # Goal yaw of the fingers.
    obj_i = jnp.clip(ph["yaw"] - YAW_OBJ, 0, N_OBJ - 1)
    obj_yaw = rotations.yaw_of(p.obj_mat[obj_i]) + jnp.asarray(_YAW_SHIFT)[obj_i]
    yaw_obj = rotations.wrap_angle(obj_yaw, jnp.asarray(_YAW_PERIOD)[obj_i])
    yaw_cab = rotations.wrap_angle(p.fix_yaw[3], jnp.pi)
    push_dir = p.fix_pos[pfix, :2] - p.obj_pos[pobj, :2]
    yaw_push = rotations.wrap_angle(jnp.arctan2(push_dir[0], -push_dir[1]), jnp.pi)
    yaw = jnp.select(
        [
            ph["yaw"] == YAW_KEEP,
            ph["yaw"] == YAW_NOMINAL,
            ph["yaw"] == YAW_CABINET,
            ph["yaw"] == YAW_PUSH,
        ],
        [mem.yaw, jnp.zeros_like(mem.yaw), yaw_cab, yaw_push],
        yaw_obj,
    )

    delta = target - p.eef_pos
    v = POS_GAIN * delta / cfg.pos_scale
    n = jnp.linalg.norm(v)
    v = v * jnp.minimum(1.0, ph["speed"] / jnp.maximum(n, 1e-9))
    R_goal = rotations.rot_z(yaw) @ jnp.asarray(_R_DOWN, p.eef_mat.dtype)
    w = jnp.clip(ROT_GAIN * rotation_action(cfg, p.eef_mat, R_goal), -MAX_ROT, MAX_ROT)
    grip = jnp.where(ph["grip"] > 0, 1.0, -1.0)
    action = jnp.concatenate([v, w, grip[None]]).astype(jnp.float32)

    progress = jnp.select(
        [ph["until"] == UNTIL_OPEN, ph["until"] == UNTIL_CLOSED, ph["until"] == UNTIL_PUSHED],
        [
            jnp.maximum(OPEN_GOAL - p.drawer, 0.0),
            jnp.maximum(p.drawer - CLOSED_GOAL, 0.0),
            jnp.linalg.norm((p.fix_pos[pfix] - p.obj_pos[pobj])[:2]),
        ],
        jnp.linalg.norm(delta),
    )
    t = mem.t + 1
    done = ((progress < ph["tol"]) & (t >= ph["wait"])) | (t >= ph["timeout"])
    last = jnp.asarray(TABLE["length"])[task]  # index of the hold phase
    nxt = jnp.where(done, jnp.minimum(mem.phase + 1, last), mem.phase)
    held = p.obj_pos[jnp.clip(ph["held"], 0, N_OBJ - 1)]
    lost = (ph["held"] >= 0) & (jnp.linalg.norm(held - p.eef_pos) > LOST_DIST)
    nxt = jnp.where(lost, mem.phase - ph["retry"], nxt)
    done = done | lost
    new = ExpertMemory(
        phase=nxt,
        t=jnp.where(done, 0, t),
        start=jnp.where(done, p.eef_pos, mem.start),
        yaw=yaw,
    )
    return action, new
