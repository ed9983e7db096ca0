"""bench.demo_host at a tiny size: every stage is timed, and the definition it times the
conversion against gives the conversion's values."""

import numpy as np

from bench import demo_host
from gam_jax.data.writer import depth_to_mm


def test_measures_every_stage_at_a_tiny_size():
    rec = demo_host.measure(num_envs=3, size=16, chunk=2, steps=5, repeat=1)
    for k in ("depth_to_mm_ms", "depth_definition_ms", "copies_ms", "write_episode_ms"):
        assert rec[k] > 0, k
    assert (rec["num_envs"], rec["size"], rec["episode_steps"]) == (3, 16, 5)
    d = np.random.default_rng(0).uniform(-1, 70, (2, 3, 2, 16, 16)).astype(np.float32)
    d.flat[::7] = np.nan
    np.testing.assert_array_equal(demo_host.definition_mm(d), depth_to_mm(d))
