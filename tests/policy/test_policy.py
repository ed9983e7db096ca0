"""Rollout policy: cached path == full recompute, validation, denormalisation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.models import gam
from gam_jax.policy import NormStats, ObservationError, Policy, PolicyConfig
from gam_jax.policy import validate_observation as validate
from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS, fake_t5

N, HIST, S, L, E = 2, 2, 28, 6, 16


def _config(mode, causal):
    cfg = gam.get_config("gam-small", image_size=S, history=HIST, chunk=4)
    return cfg.replace(
        deep_causal_mask=causal,
        predictor=dataclasses.replace(
            cfg.predictor, language_mode=mode, language_len=L, language_dim=E
        ),
    )


def _language(texts):
    """A deterministic stand-in for the T5 encoder: (n, L, E) states and masks."""
    return fake_t5(texts, L, E)


@pytest.fixture(
    scope="module",
    params=[("prefix", True), pytest.param(("cross_attn", False), marks=pytest.mark.slow)],
    ids=["prefix-causal", "cross_attn-noncausal"],
)
def setup(request):
    cfg = _config(*request.param)
    params = gam.init(cfg, jax.random.key(0))
    # Non-zero LayerScales: a fresh predictor is the identity and would hide cache bugs.
    params = jax.tree_util.tree_map_with_path(
        lambda p, x: x + 0.3 if "gamma" in jax.tree_util.keystr(p) else x, params
    )
    policy = Policy(
        cfg,
        params,
        ACTION_STATS,
        PROPRIO_STATS,
        language_encoder=_language,
        policy_config=PolicyConfig(num_envs=N),
    )
    model = gam.GAM(cfg)
    return cfg, params, policy, jax.jit(model.forward), jax.jit(model.encode)


def _obs(rng):
    return {
        "images": rng.integers(0, 256, (N, 2, S, S, 3), dtype=np.uint8),
        "proprio": rng.uniform(-1, 3, (N, 7)).astype(np.float32),
        "view_mask": np.array([[True, True], [True, False]]),
    }


def test_cached_path_equals_full_recompute(setup):
    """Every act() equals GAM.forward on the explicit window (the training path).

    While the window fills, the reference window is left-padded to H steps with
    step_valid False (the data's layout at an episode start), so one compiled forward
    serves every step and the padding path is checked against the policy's short window.
    """
    cfg, params, policy, forward, encode = setup
    texts = ["open the drawer", "put the bowl on the plate"]
    policy.reset(texts)
    emb, mask = _language(texts)
    rng = np.random.default_rng(0)
    frames, proprio, prev = [], [], []
    last = np.zeros((N, cfg.chunk, 7), np.float32)
    errors = []
    for t in range(2 * HIST + 1):  # the window fills, then slides
        obs = _obs(rng)
        raw = policy.act(obs)
        frames.append(obs["images"])
        proprio.append(PROPRIO_STATS.normalize(obs["proprio"]))
        prev.append(last)
        pad = max(0, HIST - 1 - t)
        win = slice(max(0, t + 1 - HIST), t + 1)

        def window(seq):
            x = np.stack(seq[win], 1)
            return np.concatenate([np.zeros_like(x[:, :1]).repeat(pad, 1), x], 1)

        step_valid = np.broadcast_to(np.arange(HIST) >= pad, (N, HIST))
        views = np.broadcast_to(obs["view_mask"][:, None], (N, HIST, 2))
        out = forward(
            params,
            encode(params, jnp.asarray(window(frames))),
            jnp.asarray(window(proprio)),
            jnp.asarray(window(prev)),
            jnp.asarray(emb),
            jnp.asarray(mask),
            jnp.asarray(step_valid),
            jnp.asarray(views),
        )
        full = np.asarray(out["actions_refine"][:, -1])
        errors.append(float(np.abs(full - policy.last_actions_normalized).max()))
        np.testing.assert_allclose(raw, ACTION_STATS.denormalize(full), rtol=1e-4, atol=1e-4)
        last = policy.last_actions_normalized
    assert policy.t == 2 * HIST + 1
    assert max(errors) <= 1e-5, errors
    # The two environments got different instructions and inputs.
    assert np.abs(full[0] - full[1]).max() > 1e-3


def test_denormalisation_formula():
    y = np.array([[-1.0, 0.0, 1.0, 0.5, -0.5, 2.0, 0.7]])
    x = ACTION_STATS.denormalize(y)
    # (y + 1) / 2 * (q99 - q01 + eps) + q01 on dims 0..5; the gripper stays raw.
    np.testing.assert_allclose(x[0, :6], [-1.0, 0.0, 3.0, 0.25, -0.25, 1.0], atol=1e-6)
    assert x[0, 6] == pytest.approx(0.7)
    np.testing.assert_allclose(ACTION_STATS.normalize(x), y, atol=1e-6)
    assert NormStats.from_dict(ACTION_STATS.to_dict()).to_dict() == ACTION_STATS.to_dict()


def _valid_obs():
    return _obs(np.random.default_rng(1))


KW = dict(num_envs=N, views=2, image_size=S, proprio_dim=7)


def test_validation_names_field_and_env():
    ok = validate(_valid_obs(), **KW)
    assert ok["view_mask"].dtype == bool
    o = _valid_obs()
    o["proprio"][1, 2] = np.nan
    with pytest.raises(ObservationError, match=r"'proprio'.*env\(s\) 1.*dims \[2\]"):
        validate(o, **KW)
    o = _valid_obs()
    o["proprio"][0, 0] = 5e3
    with pytest.raises(ObservationError, match=r"'proprio'\] exceeds.*env\(s\) 0"):
        validate(o, **KW)
    o = _valid_obs()
    o["images"] = o["images"].astype(np.float32)
    with pytest.raises(ObservationError, match=r"'images'\] has dtype float32"):
        validate(o, **KW)
    o = _valid_obs()
    o["images"] = o["images"][:, :1]
    with pytest.raises(ObservationError, match=r"'images'\] has shape"):
        validate(o, **KW)
    o = _valid_obs()
    o["view_mask"] = np.array([[True, True], [False, False]])
    with pytest.raises(ObservationError, match=r"'view_mask'\] has no valid view in env\(s\) 1"):
        validate(o, **KW)
    with pytest.raises(ObservationError, match="missing 'proprio'"):
        validate({"images": o["images"]}, **KW)
    with pytest.raises(ObservationError, match="unknown keys"):
        validate({**_valid_obs(), "depth": 0}, **KW)


def test_full_model_causality(setup):
    """Changing step 1 leaves step 0 unchanged: in the predictor always, and after the
    deep blocks when their global attention is step-causal (deep_causal_mask); without
    it (the reference default) step 0's refined action sees the predicted step 1."""
    cfg, params, _, forward, encode = setup
    rng = np.random.default_rng(3)
    images = rng.integers(0, 256, (N, HIST, 2, S, S, 3), dtype=np.uint8)
    proprio = rng.standard_normal((N, HIST, 7)).astype(np.float32)
    prev = rng.standard_normal((N, HIST, cfg.chunk, 7)).astype(np.float32)
    emb, mask = _language(["a", "b"])

    def run(imgs, prop):
        tok = encode(params, jnp.asarray(imgs))
        ones = jnp.ones((N, HIST), bool)
        return forward(params, tok, prop, prev, emb, mask, ones, jnp.ones((N, HIST, 2), bool))

    base = run(images, proprio)
    images2, proprio2 = images.copy(), proprio.copy()
    images2[:, 1] = rng.integers(0, 256, images2[:, 1].shape)
    proprio2[:, 1] += 1.0
    out = run(images2, proprio2)
    d = lambda k, s: float(jnp.abs(out[k][:, s] - base[k][:, s]).max())
    assert d("next_tokens", 0) == 0.0 and d("actions_direct", 0) == 0.0
    assert d("actions_direct", 1) > 1e-4 and d("actions_refine", 1) > 1e-4
    if cfg.deep_causal_mask:
        assert d("actions_refine", 0) == 0.0
    else:
        assert d("actions_refine", 0) > 1e-6


def test_policy_refuses_bad_use(setup):
    cfg, params, _, _, _ = setup
    policy = Policy(
        cfg, params, ACTION_STATS, language_encoder=_language, policy_config=PolicyConfig(N)
    )
    with pytest.raises(RuntimeError, match="reset"):
        policy.act(_valid_obs())
    with pytest.raises(ValueError, match="3 instructions for 2 environments"):
        policy.reset(["a", "b", "c"])
    with pytest.raises(ValueError, match="language_encoder"):
        Policy(cfg, params, ACTION_STATS)
    with pytest.raises(ValueError, match="action_stats have 3 dims"):
        Policy(cfg, params, NormStats(np.zeros(3), np.ones(3), np.ones(3, bool)), None,
               language_encoder=_language)  # fmt: skip


def test_host_phase_equals_device_cond_and_has_no_cond(setup):
    """``step(phase=...)`` chosen on the host gives what the in-program ``lax.cond`` gives,
    and the steady-state ("slide") program holds no cond or switch (on a GPU each one
    copies its predicate to the host and waits, mid-step)."""
    import importlib

    step_lib = importlib.import_module("gam_jax.policy.step")  # the package exports step()
    cfg, params, policy, _, _ = setup
    model = policy.model
    emb, mask = _language(["a", "b"])
    lang = step_lib.language_state(model, params, jnp.asarray(emb), jnp.asarray(mask))
    s_cond = s_host = step_lib.init_state(model, lang, N, HIST)
    f = jax.jit(step_lib.step, static_argnums=0, static_argnames=("decode_horizon", "phase"))
    rng = np.random.default_rng(1)
    for t in range(HIST + 2):
        o = _obs(rng)
        args = (jnp.asarray(o["images"]), jnp.asarray(PROPRIO_STATS.normalize(o["proprio"])),
                jnp.asarray(o["view_mask"]))  # fmt: skip
        a_cond, s_cond = f(model, params, s_cond, *args)
        a_host, s_host = f(model, params, s_host, *args, phase=step_lib.phase_for(t, HIST))
        np.testing.assert_allclose(np.asarray(a_host), np.asarray(a_cond), rtol=1e-5, atol=1e-6)
    for horizon in (None, HIST):
        jaxpr = str(jax.make_jaxpr(
            lambda s, *a, h=horizon: step_lib.step(model, params, s, *a, decode_horizon=h, phase="slide")
        )(s_host, *args))  # fmt: skip
        assert " cond[" not in jaxpr and "cond(" not in jaxpr, horizon
        auto = str(jax.make_jaxpr(lambda s, *a: step_lib.step(model, params, s, *a))(s_host, *args))
        assert "cond" in auto  # the check above can fail
    with pytest.raises(ValueError, match="phase"):
        step_lib.step(model, params, s_host, *args, phase="slid")


def test_act_donates_the_state(setup):
    """Policy.act hands its old state's buffers to the new state (XLA donation): the
    state is held once, not twice, during a step (16.5 GiB at 500 worlds of GAM-Giant)."""
    _, _, policy, _, _ = setup
    policy.reset(["open the drawer", "close the drawer"])
    rng = np.random.default_rng(1)
    policy.act(_obs(rng))
    old = policy._state
    policy.act(_obs(rng))
    leaves = jax.tree_util.tree_leaves(old)
    assert leaves and all(x.is_deleted() for x in leaves if hasattr(x, "is_deleted"))
    assert not any(x.is_deleted() for x in jax.tree_util.tree_leaves(policy._state))
    policy.act(_obs(rng))  # the new state steps on
