"""The demonstration -> training sample -> policy -> environment chain agrees, in-process.

A scripted expert's control-step actions (environment units, [-1, 1]) are written as a
demonstration (:func:`gam_jax.sim.demos._episode_steps`: metres / radians, gripper +1 / -1),
as episode records (:class:`gam_jax.data.sim_records.SimRecordWriter`), read back by the
grain pipeline in evaluation mode, and every sample's action chunk is turned back into
environment units the way a rollout does it: the policy directory's statistics
(:func:`gam_jax.train.policies.norm_stats`), ``NormStats.denormalize`` (``Policy.act``) and
:class:`gam_jax.sim.policies.GAMPolicy`'s unit conversion. The chunk of the sample anchored
at frame t must be the expert's actions t .. t+C-1 (the ones the evaluator executes after
the policy call that sees frame t), and the sample's proprio the rollout's normalised
proprio. No simulator runs here; tests/sim/_worker.py replays such chunks in MJX.
"""

import numpy as np

from gam_jax.data import grain_pipeline
from gam_jax.data.augment import AugmentConfig
from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.sim_records import SimRecordWriter
from gam_jax.data.window import WindowConfig
from gam_jax.data.writer import depth_to_mm
from gam_jax.sim import demos
from gam_jax.sim.controller import ControlConfig
from gam_jax.sim.policies import GAMPolicy
from gam_jax.train.policies import norm_stats

S, H, C = 16, 2, 8
LENGTHS = (21, 34)


def _expert_episode(T: int, seed: int):
    """What BatchedEnv.run_expert records for T control steps: (env actions, cat dict)."""
    rng = np.random.default_rng(seed)
    act = rng.uniform(-1.2, 1.2, (T, 7)).astype(np.float32)  # experts may exceed [-1, 1]
    act[:, 6] = np.where(np.arange(T) > T // 2, 1.0, -1.0)  # open, then close
    K = np.array([[20.0, 0, 8], [0, 20, 8], [0, 0, 1]], np.float32)
    cat = {
        "images": rng.integers(0, 256, (T, 2, S, S, 3), dtype=np.uint8),
        "depth": depth_to_mm(rng.uniform(0.2, 1.5, (T, 2, S, S)).astype(np.float32)),
        "intrinsics": np.broadcast_to(K, (T, 2, 3, 3)).copy(),
        "extrinsics": np.broadcast_to(np.eye(4, dtype=np.float32), (T, 2, 4, 4)).copy(),
        "proprio": rng.normal(size=(T, 7)).astype(np.float32),
        "action": act,
    }
    return act, cat


class _Denormalising:
    """Policy.act's last step: normalised chunks -> the action statistics' raw units."""

    def __init__(self, chunks, stats):
        self.chunks, self.stats, self.num_envs = chunks, stats, None

    def reset(self, instructions):
        pass

    def act(self, obs):
        return self.stats.denormalize(self.chunks)


def test_dataset_chunks_are_the_expert_actions_in_env_units(tmp_path):
    control = ControlConfig()
    episodes = {}
    with SimRecordWriter(tmp_path, "gam_sim", image_size=S) as w:
        for i, T in enumerate(LENGTHS):
            act, cat = _expert_episode(T, i)
            steps = demos._episode_steps(cat, T, control)
            eid = f"episode_{i:07d}"
            w.add_episode(eid, steps, language="pick up the yellow can", task="lift_can")
            episodes[eid] = (act, cat)
    cfg = DataConfig(
        mixture=MixtureConfig(datasets=("gam_sim",), gam_sim_weight=1.0),
        data_dir=str(tmp_path),
        window=WindowConfig(H=H, C=C),
        augment=AugmentConfig(image_size=S),
        backend="grain",
        train=False,
    )
    pipe = grain_pipeline.build(cfg, process_index=0, process_count=1)
    action_stats, proprio_stats = norm_stats(pipe.stats(), None)  # the policy directory's
    seen = 0
    for i in range(len(pipe.dataset)):
        s = pipe.dataset[i]
        act, cat = episodes[s["_episode"].decode()]
        T, t = len(act), int(s["_frame"])
        chunk = GAMPolicy(_Denormalising(s["actions"][H - 1][None], action_stats), control)
        got = chunk.act({"images": None, "proprio": np.zeros((1, 7), np.float32)})[0]
        want = act[np.minimum(np.arange(t, t + C), T - 1)]  # the last action repeated
        np.testing.assert_allclose(got[:, :6], want[:, :6], rtol=1e-5, atol=1e-5)
        # The gripper: raw 1 = close / 0 = open, read by the controller's threshold.
        closes = got[:, 6] > control.gripper_threshold
        np.testing.assert_array_equal(closes, want[:, 6] > control.gripper_threshold)
        np.testing.assert_array_equal(s["action_pad_mask"][H - 1], np.arange(t, t + C) < T)
        # Proprio: the rollout normalises the live proprio with the saved statistics.
        np.testing.assert_allclose(
            s["proprio"][H - 1], proprio_stats.normalize(cat["proprio"][t]), atol=1e-5
        )
        # The previous chunk is the one executed before frame t (zeros before the start).
        prev = s["prev_actions"][H - 1]
        if t >= C:
            np.testing.assert_allclose(
                prev[:, :6], action_stats.normalize(s_raw(act, t - C))[:, :6], atol=1e-5
            )
        else:
            assert not prev[: C - t].any()
        seen += 1
    assert seen == sum(LENGTHS)


def s_raw(act: np.ndarray, start: int) -> np.ndarray:
    """Expert env-unit actions start .. start+C-1 in the dataset's raw units."""
    from gam_jax.sim.policies import to_physical_units

    a = to_physical_units(act[start : start + C], ControlConfig())
    a[:, 6] = a[:, 6] > 0.5
    return a
