"""bench.action_baselines: the history-only predictors' L1 on hand-made batches."""

import numpy as np
import pytest

from bench.action_baselines import baselines


def _batch(prev, act, step_mask=None):
    B, H, C, A = act.shape
    return {
        "prev_actions": prev,
        "actions": act,
        "step_mask": np.ones((B, H), bool) if step_mask is None else step_mask,
        "action_pad_mask": np.ones((B, H, C), bool),
        "action_dim_mask": np.ones((B, A), bool),
    }


def test_a_ramp_is_extrapolated_exactly_and_not_held():
    t = np.arange(16, dtype=np.float64)  # a(t) = t / 10 on every dimension
    prev = np.broadcast_to((t[:8] / 10)[None, None, :, None], (1, 1, 8, 2))
    act = np.broadcast_to((t[8:] / 10)[None, None, :, None], (1, 1, 8, 2))
    r = baselines(_batch(prev, act))
    assert r["extrapolate"] == pytest.approx(0.0, abs=1e-12)
    assert r["hold_last"] == pytest.approx(np.mean(np.arange(1, 9)) / 10)  # 0.45
    assert r["prev_chunk"] == pytest.approx(0.8)
    assert r["mean"] == pytest.approx(np.mean(t[8:]) / 10)  # 1.15


def test_masked_steps_do_not_count():
    prev = np.zeros((1, 2, 4, 1))
    act = np.stack([np.zeros((4, 1)), np.full((4, 1), 5.0)])[None]  # step 1 is far off
    r = baselines(_batch(prev, act, step_mask=np.array([[True, False]])))
    assert r == {"mean": 0.0, "hold_last": 0.0, "prev_chunk": 0.0, "extrapolate": 0.0}
