"""Scene building: both Panda variants compile with one interface (no MJX here)."""

import mujoco
import numpy as np
import pytest

from gam_jax.sim import assets, robots, scene


def _menagerie_or_skip():
    try:
        assets.menagerie_panda()
    except FileNotFoundError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def default_scene():
    return scene.build()


def test_robosuite_assets_found_without_import():
    root = assets.robosuite_assets()
    assert (root / "robots/panda/robot.xml").is_file()


@pytest.mark.parametrize("robot", ["robosuite", "menagerie"])
def test_home_keyframe_and_interface(robot):
    if robot == "menagerie":
        _menagerie_or_skip()
    sc = scene.build(scene.SceneConfig(robot=robot))
    m = sc.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site_xpos[sc.eef_site], scene.HOME_EEF, atol=1e-5)
    # Fingertips point down, fingers close along world y.
    np.testing.assert_allclose(
        d.site_xmat[sc.eef_site].reshape(3, 3), np.diag([1, -1, -1]), atol=1e-4
    )
    assert [m.camera(i).name for i in range(m.ncam)] == list(scene.CAMERAS)
    assert len(sc.arm_ctrl) == 7 and len(sc.finger_qpos) == 2
    # The hand and fingers collide with everything (bit 0); the arm links only through
    # their capsules, which touch the table, objects and fixtures but not the robot.
    robot_geoms = [
        i
        for i in range(m.ngeom)
        if m.body_rootid[m.geom_bodyid[i]] == m.body_rootid[m.body(sc.robot.hand_body).id]
    ]
    colliding = [i for i in robot_geoms if m.geom_contype[i] or m.geom_conaffinity[i]]
    arm = [i for i in colliding if m.body(m.geom_bodyid[i]).name in robots.ARM_BODIES]
    hand = [m.geom(i).name for i in colliding if i not in arm]
    assert hand and all(("hand" in n or "pad" in n or "finger" in n) for n in hand), hand
    assert {m.body(m.geom_bodyid[i]).name for i in arm} == set(robots.ARM_BODIES)
    for i in arm:
        assert m.geom_type[i] == mujoco.mjtGeom.mjGEOM_CAPSULE
        assert (m.geom_contype[i], m.geom_conaffinity[i]) == (robots.ARM_COLLIDE, 0)
    for i in colliding:  # no robot geom accepts the arm's bit: no self-collision
        assert not m.geom_conaffinity[i] & robots.ARM_COLLIDE
    for name in ("table", "red_cube", "plate", "basket_wall0", "cab_top", "drawer_handle"):
        assert m.geom_conaffinity[m.geom(name).id] & robots.ARM_COLLIDE, name
    # At home the arm touches nothing.
    assert d.ncon == 0 or all(
        m.geom_bodyid[c.geom[0]] not in m.geom_bodyid[arm] for c in d.contact[: d.ncon]
    )
    # Servos are critically damped at home: kv^2 = 4 kp I (joint damping counted).
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    for a, dof in zip(sc.arm_ctrl, sc.arm_dof, strict=True):
        kp, kv = m.actuator_gainprm[a, 0], -m.actuator_biasprm[a, 2] + m.dof_damping[dof]
        assert kp == pytest.approx(M[dof, dof] * scene.SERVO_OMEGA**2, rel=1e-6)
        assert kv == pytest.approx(2 * scene.SERVO_OMEGA * M[dof, dof], rel=1e-6)


def test_home_holds_still(default_scene):
    """Gravity compensation + servos: 2 s at the home command moves nothing."""
    sc = default_scene
    m = sc.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    for _ in range(400):
        mujoco.mj_step(m, d)
    np.testing.assert_allclose(d.site_xpos[sc.eef_site], scene.HOME_EEF, atol=2e-4)
    # Objects rest on the table at their half heights.
    z = d.xpos[sc.object_body][:, 2]
    assert np.all(np.abs(z - np.array([0.02, 0.02, 0.02, 0.02, 0.018])) < 2e-3), z


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="SceneConfig.robot"):
        scene.SceneConfig(robot="ur5")
    with pytest.raises(ValueError, match="SceneConfig.timestep"):
        scene.SceneConfig(timestep=0.05)
    with pytest.raises(ValueError, match="robot must be one of"):
        robots.load("kuka")


def test_link_capsules_enclose_their_collision_meshes():
    """Every vertex of each link's collision mesh lies inside one of its capsules."""
    r = robots.load(arm_collision=False)
    m = r.spec.compile()
    for body in robots.ARM_BODIES:
        caps = robots.fit_link_capsules(m, body)
        assert 1 <= len(caps) <= 2
        b = m.body(body).id
        for g in range(m.ngeom):
            if m.geom_bodyid[g] != b or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
                continue
            if m.geom_group[g] != 3:
                continue
            mesh = m.geom_dataid[g]
            adr, n = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.geom_quat[g])
            p = m.mesh_vert[adr : adr + n] @ rot.reshape(3, 3).T + m.geom_pos[g]
            gap = np.full(len(p), np.inf)
            for a, z, rad in caps:
                seg = z - a
                t = np.clip((p - a) @ seg / max(seg @ seg, 1e-12), 0.0, 1.0)
                dist = np.linalg.norm(p - (a + t[:, None] * seg), axis=1)
                gap = np.minimum(gap, dist - rad)
            assert gap.max() < 1e-6, (body, gap.max())


# Joint targets (arm joint index -> rad) reached over 1.5 s from home: the base turns
# away from the fixtures, the shoulder leans forward and the wrist turns the hand up, so
# link 6 (the wrist) is driven ~8 cm into the table top while the hand stays clear.
ARM_PUSH = {0: -1.2, 1: 1.6, 3: -1.0, 5: 0.3}


def _push_wrist_into_table(sc) -> tuple[float, float, set]:
    """Steps MuJoCo C through ARM_PUSH; returns the lowest point of links 5-7's collision
    meshes, the hand's height and the (arm body, geom) pairs in contact at the end."""
    m = sc.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    start = d.ctrl[sc.arm_ctrl].copy()
    end = start.copy()
    for j, v in ARM_PUSH.items():
        end[j] = v
    for k in range(600):
        a = min(1.0, k / 300)
        d.ctrl[sc.arm_ctrl] = (1 - a) * start + a * end
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    low = np.inf
    for g in range(m.ngeom):
        if m.body(m.geom_bodyid[g]).name not in ("link5", "link6", "link7"):
            continue
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or m.geom_group[g] != 3:
            continue
        mesh = m.geom_dataid[g]
        adr, n = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
        v = m.mesh_vert[adr : adr + n] @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        low = min(low, float(v[:, 2].min()))
    arm_contacts = set()
    for c in d.contact[: d.ncon]:
        names = [m.body(m.geom_bodyid[g]).name for g in c.geom]
        for k in range(2):
            if names[k] in robots.ARM_BODIES:
                arm_contacts.add((names[k], m.geom(c.geom[1 - k]).name))
    return low, float(d.xpos[m.body(sc.robot.hand_body).id][2]), arm_contacts


@pytest.mark.parametrize("robot", ["robosuite", "menagerie"])
def test_arm_links_stop_on_the_table(robot, monkeypatch):
    """With the link capsules the wrist comes to rest on the table top; without them (as
    before) the same motion sinks it ~8 cm into the table. The hand never touches."""
    if robot == "menagerie":
        _menagerie_or_skip()
    low, hand_z, contacts = _push_wrist_into_table(scene.build(scene.SceneConfig(robot=robot)))
    assert low > -0.002, low  # the capsules enclose the meshes: at most solver penetration
    assert ("link6", "table") in contacts, contacts
    assert hand_z > 0.1
    monkeypatch.setattr(robots, "ARM_COLLISION", False)
    low_off, _, contacts_off = _push_wrist_into_table(scene.build(scene.SceneConfig(robot=robot)))
    assert low_off < -0.05, low_off
    assert not contacts_off
