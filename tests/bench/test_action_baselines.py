"""bench.action_baselines: the history-only predictors' L1 on hand-made batches."""

import numpy as np
import pytest

from bench.action_baselines import baselines, masked_l1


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


def _history_batch(rng, B=64, H=2, C=4, A=3, first_every=4):
    """Actions = a fixed linear map of the previous chunk, except at episode starts
    (prev 0), where they are a per-task constant only the instruction reveals."""
    prev = rng.normal(size=(B, H, C, A)).astype(np.float32)
    prev[::first_every] = 0.0
    task = rng.integers(0, 2, B)
    act = np.tanh(prev[:, :, ::-1, :] * 0.5)
    act[::first_every] = np.where(task[::first_every, None, None, None] == 0, 0.5, -0.5)
    batch = _batch(prev, act)
    batch["proprio"] = rng.normal(size=(B, H, 7)).astype(np.float32)
    batch["language"] = np.array([b"left", b"right"], dtype=object)[task]
    return batch


def test_history_mlp_learns_what_the_history_determines():
    from bench.action_baselines import _pool, fit_history_mlp, history_features

    rng = np.random.default_rng(0)
    tasks = {}

    class Stream:
        def __next__(self):
            return _history_batch(rng)

    x, y, m, first = history_features(_history_batch(rng), tasks)
    assert x.shape == (128, 7 + 4 * 3 + 16) and y.shape == m.shape == (128, 12)
    assert first.sum() == 32 and set(tasks) == {b"left", b"right"}
    train, test = _pool(Stream(), 40, tasks), _pool(Stream(), 4, tasks)
    l1 = fit_history_mlp(train, {"test": test}, steps=600, width=64)
    mean = masked_l1(np.zeros_like(test[1]), test[1], test[2])
    assert l1["test"] < 0.25 * mean, (l1, mean)
    # at episode starts the instruction alone gives the chunk: learned, the mean is 0.5 off
    assert l1["test_first_chunk_mean"] == pytest.approx(0.5, abs=1e-6)
    assert l1["test_first_chunk"] < 0.1
