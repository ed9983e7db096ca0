"""Session fixtures of the export tests: one tiny GAM policy, its JAX rollout, its exports
(see tests/export/common.py)."""

from __future__ import annotations

import pytest

from tests.export.common import jax_rollout, language, observations, random_params, tiny_config


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """(cfg, params, policy dir RUN/policy_7, package DA3 state dict, its cam_* tensors)."""
    pytest.importorskip("torch")
    pytest.importorskip("depth_anything_3")
    from gam_jax.models import gam
    from gam_jax.policy import save_policy
    from gam_jax.weights.da3 import load_da3
    from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS
    from tests.reference.da3_torch import reference_state_dict

    cfg = tiny_config()
    sd = reference_state_dict("da3-small")
    params = {"da3": load_da3(sd)[0], **random_params(gam.GAM(cfg).head_param_shapes())}
    run = tmp_path_factory.mktemp("run")
    policy = save_policy(
        run / "policy_7", cfg, params, ACTION_STATS, PROPRIO_STATS, t5="t5-test", tokenizer="bytes"
    )
    cam = {k: v for k, v in sd.items() if k.startswith(("cam_enc.", "cam_dec."))}
    return cfg, params, policy, sd, cam


@pytest.fixture(scope="session")
def rollout(tiny):
    """:func:`jax_rollout` of the tiny policy on :func:`observations`."""
    cfg, params, _, _, _ = tiny
    return jax_rollout(cfg, params, observations(), language)


@pytest.fixture(scope="session")
def torch_export(tiny, tmp_path_factory):
    """``torch`` export (float32) of the tiny policy's run directory."""
    from gam_jax.export import export

    out = tmp_path_factory.mktemp("exports") / "torch"
    export(tiny[2].parent, "torch", out)
    return out
