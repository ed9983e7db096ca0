"""Demonstrations written by the simulator read back through the data pipeline."""

import numpy as np
import pytest

from gam_jax.sim import tasks


def test_demo_actions_and_proprio(sim_run):
    res, meta = sim_run["res"], sim_run["meta"]
    assert [ok for _, ok in meta["demos"]] == [True, True]
    a = res["demo_lift_can_action"]
    assert a.shape[1] == 7 and set(np.unique(a[:, 6])) <= {-1.0, 1.0}
    assert a[-1, 6] == 1.0  # holding the can when the lift succeeds
    assert np.abs(a[:, :3]).max() <= 0.05 + 1e-6  # metres per step (pos_scale)
    p = res["demo_close_drawer_proprio"]
    assert np.abs(np.diff(p[:, :3], axis=0)).max() < 0.05


def test_demo_actions_replayed_through_the_evaluator_succeed(sim_run):
    """An oracle policy returning the demonstrations' own chunks (dataset units, gripper
    1 / 0) from the same scene seeds, executed by the evaluator C = 8 at a time, succeeds
    at the demonstrations' own step: what a policy is trained to output is what the
    evaluator runs (action frame t..t+C-1, units, gripper convention, no action repeat)."""
    res = sim_run["res"]
    lengths = [len(res[f"demo_{t}_action"]) for t in ("lift_can", "close_drawer")]
    assert res["replay_success"].tolist() == [True, True]
    assert res["replay_length"].tolist() == lengths


def test_demos_read_back_through_the_data_pipeline(sim_run, tmp_path):
    from gam_jax import batch as batch_layout
    from gam_jax.data import pipeline
    from gam_jax.data.config import DataConfig, MixtureConfig
    from gam_jax.data.loader import Loader
    from gam_jax.data.window import WindowConfig

    cfg = DataConfig(
        mixture=MixtureConfig(datasets=("gam_sim_test",), gam_sim_weight=1.0),
        window=WindowConfig(H=2, C=3),
        data_dir=str(sim_run["dir"] / "rlds"),
        stats_dir=str(tmp_path),
        batch_size=4,
        shuffle_buffer=8,
        episode_buffer=2,
        train=False,
    )
    p = pipeline.build(cfg, progress=False)
    assert p.with_depth
    b = next(Loader(p))
    S = b["images"].shape[-2]
    batch_layout.validate(b, H=2, V=2, C=3, S=S, batched=True, where="gam_sim_test")
    langs = {x.decode() for x in b["language"]}
    assert langs <= {tasks.TASKS["lift_can"].instruction, tasks.TASKS["close_drawer"].instruction}
    assert b["view_mask"].all() and b["images"].max() > 0
    assert b["depth_mask"].mean() > 0.5
    d = b["depth"][b["depth_mask"]]
    assert 0.02 < d.min() and d.max() < 3.0  # metres
    assert b["intrinsics"].any() and b["extrinsics"][..., 3, 3].max() == pytest.approx(1.0)
