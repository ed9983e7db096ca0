"""The batched MJX-Warp simulator (results computed once by ``_worker.py``)."""

import numpy as np
import pytest

from gam_jax.sim import perturb, tasks


@pytest.fixture(scope="module")
def res(sim_run):
    return sim_run["res"]


def test_expert_success_per_task(sim_run):
    r = sim_run["res"]
    summary = sim_run["meta"]["expert_summary"]
    assert set(summary["per_task"]) == set(tasks.TASK_NAMES)
    for name, row in summary["per_task"].items():
        assert row["success"] == 1.0, (name, row)
        limit = tasks.TASKS[name].max_steps
        assert 20 < row["mean_length"] < limit, (name, row)
    assert r["expert_success"].all() and not r["expert_failed"].any()
    assert (r["expert_length"] < tasks.max_steps_table()[r["expert_task"]]).all()


def test_determinism_by_seed(res):
    np.testing.assert_array_equal(res["det_a"], res["det_b"])
    assert (
        np.abs(res["det_other_qpos0"] - res["det_qpos0"]).max() > 0.01
    )  # another seed, another layout
    assert (res["chunk_t"] == 8).all()


def test_observation_layout(res):
    N = res["obs_images"].shape[0]
    assert res["obs_images"].dtype == np.uint8 and res["obs_images"].shape[1:] == (2, 32, 32, 3)
    assert res["obs_depth"].shape == (N, 2, 32, 32) and res["obs_depth"].dtype == np.float32
    assert res["obs_proprio"].shape == (N, 7)
    # Proprio at home: fingertips at HOME_EEF pointing down (axis-angle pi about x), open.
    np.testing.assert_allclose(
        res["obs_proprio"][:, :3], np.tile([0.45, 0, 0.22], (N, 1)), atol=2e-3
    )
    # +pi, not -pi: the rotation vector has no sign flip at the half turn (state.proprio)
    np.testing.assert_allclose(res["obs_proprio"][:, 3], np.pi, atol=1e-2)
    np.testing.assert_allclose(res["obs_proprio"][:, 6], 0.08, atol=1e-3)
    for a in (0, 1):  # both cameras see several objects' colours across the batch
        assert res["obs_images"][:, a].std() > 10


def _table_fraction(K, E, depth, flip=False):
    S = depth.shape[-1]
    u, v = np.meshgrid(np.arange(S) + 0.5, np.arange(S) + 0.5)  # pixel centres
    z = depth
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    if flip:  # MuJoCo's camera axes instead of OpenCV's
        y, z = -y, -z
    pts = np.stack([x, y, z, np.ones_like(z)], -1) @ E.T
    ok = depth > 0
    return np.mean(np.abs(pts[..., 2][ok]) < 0.003)


def test_depth_intrinsics_extrinsics_are_opencv_camera_to_world(res):
    """Back-projecting rendered depth through K and the camera-to-world extrinsics puts
    the table's pixels on the plane z = 0 (about half of each view sees the table)."""
    K, E, D = res["obs_intrinsics"], res["obs_extrinsics"], res["obs_depth"]
    for j in range(3):
        for view in (0, 1):
            good = _table_fraction(K[j, view], E[j, view], D[j, view])
            bad = _table_fraction(K[j, view], E[j, view], D[j, view], flip=True)
            assert good > 0.35 and bad < 0.05, (j, view, good, bad)
    np.testing.assert_allclose(E[:, :, 3], np.tile([0, 0, 0, 1.0], (E.shape[0], 2, 1)))
    R = E[:, :, :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5
    )


def _diff(res, i, view):
    return np.abs(res["pert_images"][i, view].astype(float) - res["pert_images"][0, view]).mean()


def test_perturbation_axes(sim_run, res):
    axes, levels = res["pert_axis"], res["pert_level"]
    row = {(int(a), int(lv)): i for i, (a, lv) in enumerate(zip(axes, levels, strict=True))}
    q, mocap, ext = res["pert_qpos"], res["pert_mocap"], res["pert_extrinsics"]
    instr = sim_run["meta"]["pert_instructions"]
    for a, name in enumerate(perturb.AXES):  # level 0 is the nominal world, exactly
        i = row[(a, 0)]
        np.testing.assert_array_equal(res["pert_images"][i], res["pert_images"][0], err_msg=name)
        np.testing.assert_array_equal(q[i], q[0], err_msg=name)
        assert instr[i] == instr[0]
    at = lambda name: row[(perturb.AXES.index(name), 3)]  # noqa: E731
    i = at("camera")
    assert _diff(res, i, 0) > 5 and _diff(res, i, 1) == 0
    assert np.linalg.norm(ext[i, 0, :3, 3] - ext[0, 0, :3, 3]) == pytest.approx(
        3 * perturb.CAMERA_SHIFT, rel=1e-4
    )
    for name in ("lighting", "texture"):
        i = at(name)
        assert _diff(res, i, 0) > 3 and _diff(res, i, 1) > 3, name
        np.testing.assert_array_equal(q[i], q[0])
        np.testing.assert_array_equal(ext[i], ext[0])
    i = at("noise")
    noise = res["pert_images"][i].astype(float) - res["pert_clean_images"][i]
    assert noise.std() == pytest.approx(3 * perturb.NOISE_STD, rel=0.1)
    np.testing.assert_array_equal(res["pert_clean_images"][i], res["pert_images"][0])
    i = at("robot_init")
    arm = slice(0, 7)
    assert 0.03 < np.std(q[i, arm] - q[0, arm]) < 0.3
    np.testing.assert_array_equal(q[i, 9:], q[0, 9:])  # objects and drawer untouched
    i = at("layout")
    np.testing.assert_array_equal(q[i, arm], q[0, arm])
    assert 0.01 < np.abs(mocap[i] - mocap[0]).max() < 0.2
    i = at("language")
    np.testing.assert_array_equal(res["pert_images"][i], res["pert_images"][0])
    assert instr[i] == tasks.TASKS[tasks.TASK_NAMES[0]].paraphrases[2] != instr[0]


def test_unstable_world_is_failed_and_the_rest_continue(res):
    failed = res["nan_failed"]
    assert failed[3] and failed.sum() == 1
    assert res["nan_done"][3] and res["nan_done"].sum() == 1
    assert res["nan_qpos_finite"].all()  # parked at home, not propagating NaN
    assert res["nan_t"][3] == 1 and (np.delete(res["nan_t"], 3) == 2).all()


def test_contact_and_constraint_buffers_have_headroom(sim_run):
    b = sim_run["meta"]["buffers"]
    assert b["contacts"] < 0.6 * b["contacts_capacity"]
    assert b["constraints"] < 0.6 * b["constraints_capacity"]


def test_arm_links_stop_on_the_table_in_mjx(res):
    """MJX-Warp: the push that sinks link 6 8-9 cm into the table without the arm capsules
    leaves it resting on the table (or a fixture) in every world, the hand clear."""
    assert (res["push_link6_low"] > -0.002).all(), res["push_link6_low"]
    assert (res["push_hand_z"] > 0.1).all(), res["push_hand_z"]


def test_expert_execution_noise_changes_the_path_not_the_labels(res):
    """``run_expert(action_noise=...)``: noise 0 is the clean expert exactly; 0.3 moves
    the arm elsewhere while the first recorded action (taken before any noise acted) is
    the clean one; the recorded gripper commands stay {-1, 1}; reproducible by key."""
    for k in ("qpos", "actions"):
        np.testing.assert_array_equal(res[f"noise_default_a_{k}"], res[f"noise_zero_a_{k}"])
        np.testing.assert_array_equal(res[f"noise_noisy_a_{k}"], res[f"noise_noisy_b_{k}"])
    clean, noisy = res["noise_zero_a_actions"], res["noise_noisy_a_actions"]  # (T, N, 7)
    np.testing.assert_array_equal(noisy[0], clean[0])
    assert np.abs(noisy[1:, :, :6] - clean[1:, :, :6]).max() > 1e-3
    assert set(np.unique(noisy[..., 6])) <= {-1.0, 1.0}
    assert np.abs(noisy[..., :6]).max() <= 1.0
    moved = np.abs(res["noise_noisy_a_qpos"] - res["noise_zero_a_qpos"]).max(axis=1)
    assert (moved > 1e-4).mean() > 0.9, moved
