"""The torch runtime at gam-giant shapes (DA3-giant split after block 12, SwiGLU, 40
blocks; predictor 1024 x 12 with a 77 x 768 language prefix; C = 8) on 28 px images.

Heavy (about 1.4 B parameters held by JAX and torch at once, ~12 GB of RAM, minutes on
CPU): ``pytest -m slow tests/export/test_giant.py``.
"""

from __future__ import annotations

import gc

import jax
import numpy as np
import pytest

from tests.export.common import (
    N,
    jax_rollout,
    language,
    observations,
    random_params,
    rel_err,
    runtime_rollout,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(3600)]
torch = pytest.importorskip("torch")


def test_giant_runtime_matches_the_jax_policy(tmp_path):
    from gam_jax.export import export
    from gam_jax.export.source import Checkpoint
    from gam_jax.export.torch_runtime import load
    from gam_jax.models import gam
    from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS

    cfg = gam.get_config("gam-giant", image_size=28, history=2)
    c = cfg.predictor
    lang = lambda texts: language(texts, c.language_len, c.language_dim)
    params = random_params(gam.GAM(cfg).param_shapes(), seed=3)
    out = tmp_path / "giant"
    ck = Checkpoint(cfg, params, ACTION_STATS, PROPRIO_STATS, source="", kind="test")
    m = export(ck, "torch", out)
    assert m["param_count"] == gam.param_counts(cfg)["total"]
    obs = observations(steps=3, image_size=28)  # fill (2 steps), then slide
    ref = jax_rollout(cfg, params, obs, lang)
    del params, ck
    gc.collect()
    jax.clear_caches()
    got = runtime_rollout(load(out, num_envs=N), obs, lang)
    errs = {k: rel_err(got[k], ref[k]) for k in ref}
    print("gam-giant: torch runtime vs gam_jax Policy, max rel. error:", errs)
    assert max(errs.values()) <= 1e-4, errs
    assert np.all(np.isfinite(ref["depth"])) and np.ptp(ref["norm"]) > 1e-2
