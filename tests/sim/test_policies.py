"""Policy adapters, action checks, evaluation plans and reports, videos (no MJX here)."""

import dataclasses

import numpy as np
import pytest

from gam_jax.sim import evaluator, perturb, policies, tasks, video
from gam_jax.sim.controller import ControlConfig


class FakeGAMPolicy:
    """Stands in for gam_jax.policy.Policy: batched reset / act, raw-unit actions."""

    def __init__(self, num_envs, chunk=8):
        self.num_envs, self.chunk = num_envs, chunk
        self.seen_keys, self.instructions = None, None

    def reset(self, instruction):
        self.instructions = instruction

    def act(self, observation):
        self.seen_keys = sorted(observation)
        a = np.zeros((self.num_envs, self.chunk, 7), np.float32)
        a[:, :, 0] = 0.01  # 1 cm forward per step
        a[:, :, 5] = 0.05  # 0.05 rad yaw per step
        a[:, :, 6] = 1.0  # close
        return a


def _obs(n):
    return {
        "images": np.zeros((n, 2, 16, 16, 3), np.uint8),
        "proprio": np.zeros((n, 7), np.float32),
        "intrinsics": np.zeros((n, 2, 3, 3)),
        "extrinsics": np.zeros((n, 2, 4, 4)),
    }


def test_gam_adapter_converts_units_and_passes_only_what_policy_validates():
    cfg = ControlConfig()
    fake = FakeGAMPolicy(3)
    pol = policies.GAMPolicy(fake, cfg)
    pol.reset(["a", "b", "c"])
    a = pol.act(_obs(3))
    assert fake.seen_keys == ["images", "proprio"] and fake.instructions == ["a", "b", "c"]
    np.testing.assert_allclose(
        a[0, 0], [0.01 / cfg.pos_scale, 0, 0, 0, 0, 0.05 / cfg.rot_scale, 1.0]
    )
    with pytest.raises(ValueError, match="num_envs=4"):
        pol.reset(["a", "b", "c", "d"])
    np.testing.assert_allclose(policies.to_physical_units(a, cfg), fake.act(_obs(3)), rtol=1e-6)


def test_function_and_random_policies():
    seen = {}

    def fn(obs):
        seen["instruction"] = obs["instruction"]
        return np.full((2, 4, 7), 0.02, np.float32)

    p = policies.FunctionPolicy(fn, units="physical")
    p.reset(["x", "y"])
    a = p.act(_obs(2))
    assert seen["instruction"] == ["x", "y"] and a[0, 0, 0] == pytest.approx(0.4)
    r1, r2 = policies.RandomPolicy(seed=1), policies.RandomPolicy(seed=1)
    np.testing.assert_array_equal(r1.act(_obs(2)), r2.act(_obs(2)))
    assert r1.act(_obs(2)).shape == (2, 8, 7)
    with pytest.raises(ValueError, match="units"):
        policies.FunctionPolicy(fn, units="cm")


def test_bad_actions_name_shape_or_environment():
    names = ["open_drawer"] * 4
    active = np.ones(4, bool)
    with pytest.raises(ValueError, match=r"shape \(4, 8, 6\).*N = 4"):
        policies.check_actions(np.zeros((4, 8, 6)), 4, active, names)
    with pytest.raises(ValueError, match=r"shape \(3, 8, 7\)"):
        policies.check_actions(np.zeros((3, 8, 7)), 4, active, names)
    bad = np.zeros((4, 8, 7))
    bad[2, 5, 3] = np.nan
    with pytest.raises(
        ValueError, match=r"environment\(s\) \[2\].*env 2 \(open_drawer\).*step 5, dim 3"
    ):
        policies.check_actions(bad, 4, active, names)
    # NaN from an environment that is already done is ignored.
    out = policies.check_actions(bad, 4, np.array([1, 1, 0, 1], bool), names)
    assert out.dtype == np.float32


def test_plan_and_perturbation_parsing():
    cfg = evaluator.EvalConfig(
        suite="open_drawer,lift_can", episodes=3, perturb=("camera:1,5", "noise")
    )
    plan = evaluator.Plan.of(cfg)
    assert len(plan) == 2 * 3 * (1 + 2 + 5)
    assert set(zip(plan.axis.tolist(), plan.level.tolist(), strict=True)) == {
        (-1, 0),
        (0, 1),
        (0, 5),
        *[(perturb.AXES.index("noise"), k) for k in range(1, 6)],
    }
    with pytest.raises(ValueError, match="valid axes"):
        evaluator.EvalConfig(perturb=("fog:2",))
    with pytest.raises(ValueError, match="1..5"):
        evaluator.EvalConfig(perturb=("camera:7",))
    with pytest.raises(ValueError, match="valid tasks"):
        evaluator.EvalConfig(suite="make_coffee")


def test_plan_keys_fresh_and_demo_layouts():
    from gam_jax.sim import demos

    cfg = evaluator.EvalConfig(suite="lift_can,open_drawer", episodes=3, perturb=("camera:3",))
    plan = evaluator.Plan.of(cfg)
    np.testing.assert_array_equal(plan.key, np.arange(len(plan)))  # fresh: the own index
    demo = evaluator.Plan.of(dataclasses.replace(cfg, demo_layouts=True))
    # make_demos --suite all --episodes 3: the demonstration with each key has the task
    # of the trial given its scene, and trial j is that task's demonstration j.
    names = tasks.resolve_suite("all")
    demo_tasks, _ = demos._batches(names, 3, 16)
    np.testing.assert_array_equal(demo_tasks[demo.key], demo.task)
    trials = np.tile(np.arange(3), 2 * 2)  # rows: perturbation, task, trial
    np.testing.assert_array_equal(demo.key // len(names), trials)
    # Demonstrations of one task: trial j is episode j (seed-0 evaluation of that suite).
    one = evaluator.Plan.of(
        dataclasses.replace(cfg, demo_layouts=True, demo_suite="lift_can,open_drawer")
    )
    np.testing.assert_array_equal(one.key[one.axis == -1], [0, 2, 4, 1, 3, 5])
    with pytest.raises(ValueError, match="not in demo_suite"):
        dataclasses.replace(cfg, demo_layouts=True, demo_suite="lift_can")
    # The perturbed suite replays the nominal scenes.
    nominal = demo.axis == -1
    np.testing.assert_array_equal(demo.key[nominal], demo.key[~nominal])
    assert len(set(demo.key[nominal].tolist())) == nominal.sum()


def test_summary_numbers():
    task = np.array([0, 0, 1, 1, 0, 1])
    axis = np.array([-1, -1, -1, -1, 1, 1])
    level = np.array([0, 0, 0, 0, 2, 2])
    res = {
        "task": task,
        "axis": axis,
        "level": level,
        "success": np.array([1, 0, 1, 1, 0, 1], bool),
        "length": np.array([50, 240, 30, 34, 240, 20]),
        "failed": np.array([0, 0, 0, 0, 1, 0], bool),
    }
    s = evaluator.summarize(res)
    assert s["success"] == pytest.approx(4 / 6)
    t0, t1 = tasks.TASK_NAMES[0], tasks.TASK_NAMES[1]
    assert s["per_task"][t0] == {
        "success": pytest.approx(1 / 3),
        "ci95": pytest.approx([0.0615, 0.7923], abs=1e-4),  # Wilson, 1 of 3
        "episodes": 3,
        "mean_length": pytest.approx(530 / 3),
        "unstable": 1,
    }
    assert s["per_perturbation"] == {"none": {"0": 0.75}, "lighting": {"2": 0.5}}
    assert s["per_task_perturbation"][t1]["lighting"]["2"] == 1.0
    assert s["mean_length_success"] == pytest.approx((50 + 30 + 34 + 20) / 4)


def test_video_grid_and_mp4(tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (5, 4, 12, 10, 3), dtype=np.uint8)
    border = np.array([video.GREEN, video.RED, video.GREEN, video.RED], np.uint8)
    g = video.grid(frames[0], border=border, pad=1)
    assert g.shape == (2 * 14, 2 * 12, 3)
    np.testing.assert_array_equal(g[1:13, 1:11], frames[0, 0])
    assert tuple(g[0, 0]) == video.GREEN and tuple(g[0, 12]) == video.RED
    tiles = np.stack([video.grid(f, border=border) for f in frames])
    path = video.write_mp4(tmp_path / "v.mp4", tiles, fps=20)
    import av

    with av.open(str(path)) as box:
        n = sum(1 for _ in box.decode(video=0))
    assert n == 5
    video.write_png(tmp_path / "f.png", tiles[-1])
    assert (tmp_path / "f.png").stat().st_size > 100


def test_device_frames_stay_on_the_device_through_validation():
    """A jax.Array of frames is checked by shape and dtype and passed on as it is (no copy
    to the host and back per policy call); wrong shapes and dtypes are still refused."""
    import jax.numpy as jnp

    from gam_jax.policy import ObservationError, validate_observation

    imgs = jnp.zeros((2, 2, 8, 8, 3), jnp.uint8)
    kw = dict(num_envs=2, views=2, image_size=8, proprio_dim=7)
    out = validate_observation({"images": imgs, "proprio": np.zeros((2, 7))}, **kw)
    assert out["images"] is imgs and isinstance(out["proprio"], np.ndarray)
    with pytest.raises(ObservationError, match=r"'images'\] has dtype float32"):
        validate_observation(
            {"images": imgs.astype(jnp.float32), "proprio": np.zeros((2, 7))}, **kw
        )
    with pytest.raises(ObservationError, match=r"'images'\] has shape \(1, 2, 8, 8, 3\)"):
        validate_observation({"images": imgs[:1], "proprio": np.zeros((2, 7))}, **kw)
    assert policies.GAMPolicy.device_arrays and not getattr(
        policies.RandomPolicy, "device_arrays", False
    )


def _hide(monkeypatch, *modules):
    import sys

    for m in modules:
        monkeypatch.setitem(sys.modules, m, None)  # `import m` raises ImportError


def test_mp4_without_pyav_goes_through_opencv(tmp_path, monkeypatch):
    cv2 = pytest.importorskip("cv2")
    _hide(monkeypatch, "av")
    frames = np.random.default_rng(0).integers(0, 255, (5, 13, 10, 3), dtype=np.uint8)
    path = video.write_mp4(tmp_path / "v.mp4", frames, fps=20)
    cap = cv2.VideoCapture(str(path))
    shapes = []
    while (got := cap.read())[0]:
        shapes.append(got[1].shape)
    assert shapes == [(14, 10, 3)] * 5  # odd height padded, every frame there
    assert not list(tmp_path.glob(".*tmp*"))


def test_mp4_without_pyav_nor_opencv_says_so(tmp_path, monkeypatch):
    _hide(monkeypatch, "av", "cv2")
    frames = np.zeros((2, 8, 8, 3), np.uint8)
    with pytest.raises(ImportError, match="cv2"):
        video.write_mp4(tmp_path / "v.mp4", frames)
