"""The scripted experts' phase machine on hand-made privileged states (no physics)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.sim import experts, tasks
from gam_jax.sim.controller import ControlConfig
from gam_jax.sim.state import Privileged

CFG = ControlConfig()
# One compile for every call below (eager, each call of act took ~6 s here).
_act = jax.jit(experts.act, static_argnums=0)


def _state(task: str, obj_pos, eef_pos) -> Privileged:
    obj = np.zeros((experts.N_OBJ, 3), np.float32)
    obj[:] = [0.5, 0.3, 0.82]  # the others out of the way
    obj[tasks.TASKS[task].push[0] if tasks.TASKS[task].push else 0] = obj_pos
    eye = np.broadcast_to(np.eye(3, dtype=np.float32), (experts.N_OBJ, 3, 3))
    return Privileged(
        obj_pos=jnp.asarray(obj),
        obj_mat=jnp.asarray(eye),
        obj_vel=jnp.zeros((experts.N_OBJ, 3)),
        fix_pos=jnp.asarray(np.tile([[0.6, -0.2, 0.8]], (experts.N_FIX, 1)), jnp.float32),
        fix_yaw=jnp.zeros(experts.N_FIX),
        drawer=jnp.zeros(()),
        handle=jnp.asarray([0.7, 0.0, 0.9]),
        drawer_axis=jnp.asarray([-1.0, 0.0, 0.0]),
        eef_pos=jnp.asarray(eef_pos, jnp.float32),
        eef_mat=jnp.asarray(np.diag([1.0, -1.0, -1.0]), jnp.float32),
        width=jnp.asarray(0.04),
        task=jnp.asarray(tasks.TASK_NAMES.index(task), jnp.int32),
    )


def _memory(phase: int, p: Privileged) -> experts.ExpertMemory:
    return experts.ExpertMemory(
        phase=jnp.asarray(phase, jnp.int32),
        t=jnp.asarray(3, jnp.int32),
        start=p.eef_pos,
        yaw=jnp.zeros(()),
    )


RED = experts.RED  # red_cube_on_plate picks the red cube (object 0)


@pytest.mark.parametrize("phase", [4, 5, 6])  # lift, carry above the plate, lower onto it
def test_a_lost_object_sends_the_expert_back_to_its_approach(phase):
    cube = np.array([0.45, 0.0, 0.83])
    p = _state("red_cube_on_plate", cube, cube + [0.0, 0.0, 0.10])  # the hand 10 cm above it
    p = p._replace(obj_pos=p.obj_pos.at[RED].set(cube))
    a, m = _act(CFG, p, _memory(phase, p))
    assert int(m.phase) == 0 and int(m.t) == 0  # back to "above the cube, gripper open"
    np.testing.assert_allclose(np.asarray(m.start), np.asarray(p.eef_pos))
    held = p._replace(obj_pos=p.obj_pos.at[RED].set(p.eef_pos))  # the cube in the hand
    _, m = _act(CFG, held, _memory(phase, held))
    assert int(m.phase) in (phase, phase + 1)  # carries on


def test_phases_without_an_object_in_hand_never_retry():
    cube = np.array([0.45, 0.0, 0.83])
    p = _state("red_cube_on_plate", cube, cube + [0.0, 0.0, 0.10])
    p = p._replace(obj_pos=p.obj_pos.at[RED].set(cube))
    for phase in (1, 2, 3, 7, 8):  # approach, descend, close; release, retreat
        _, m = _act(CFG, p, _memory(phase, p))
        assert int(m.phase) in (phase, phase + 1), phase


def test_every_retry_lands_on_the_approach_of_the_object_it_lost():
    n = 0
    for name, prog in experts.PROGRAMS.items():
        for i, ph in enumerate(prog):
            if ph.held < 0:
                assert ph.retry == 0, (name, i)
                continue
            to = prog[i - ph.retry]
            assert (to.ref, to.grip, to.offset) == (ph.held, 0, (0, 0, 0.10)), (name, i)
            assert prog[i].grip == 1, (name, i)
            n += 1
    assert n == 23  # 3 phases per pick-and-place (4 tasks + 2 in two_cubes), 2 in lift_can
