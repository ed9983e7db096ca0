"""Causal future predictor: block-causal mask from step ids, causality, language prefix."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.models import gam
from gam_jax.models.gam import rope
from gam_jax.models.gam.predictor import Predictor

H, V, GRID, D = 3, 2, 2, 32


def _config(mode="prefix"):
    base = gam.get_config("gam-small", image_size=14 * GRID, history=H, chunk=4)
    return base.replace(
        backbone=base.backbone.replace(width=D, heads=1),
        predictor=gam.PredictorConfig(
            width=32,
            depth=2,
            heads=2,
            ffn_hidden=64,
            language_mode=mode,
            language_len=5,
            language_dim=8,
        ),
    )


def _params(cfg, seed=0):
    """Predictor params with non-zero LayerScales (zero-init blocks are the identity)."""
    m = gam.GAM(cfg)
    p = jax.jit(m.predictor.init)(jax.random.key(seed), *m._dummy_predictor_inputs())["params"]
    return jax.tree_util.tree_map_with_path(
        lambda path, x: x + 0.5 if "gamma" in jax.tree_util.keystr(path) else x, p
    )


def _inputs(cfg, seed=0):
    rng = np.random.default_rng(seed)
    n = cfg.tokens_per_view
    return dict(
        tokens=rng.standard_normal((2, H, V, n, D)).astype(np.float32),
        proprio=rng.standard_normal((2, H, 7)).astype(np.float32),
        prev_actions=rng.standard_normal((2, H, 4, 7)).astype(np.float32),
        language_emb=rng.standard_normal((2, 5, 8)).astype(np.float32),
        language_mask=np.array([[1, 1, 1, 1, 1], [1, 1, 0, 0, 0]], bool),
        step_valid=np.ones((2, H), bool),
        view_valid=np.ones((2, H, V), bool),
    )


@pytest.fixture(scope="module", params=["prefix", "cross_attn"])
def setup(request):
    cfg = _config(request.param)
    params = _params(cfg)
    fn = jax.jit(lambda x: Predictor(cfg).apply({"params": params}, **x))
    return cfg, params, fn


def _max_diff(a, b):
    return float(jnp.abs(a - b).max())


@pytest.mark.parametrize("t", [0, 1])
def test_future_steps_do_not_change_the_past(setup, t):
    cfg, _, fn = setup
    x = _inputs(cfg)
    base = fn(x)
    y = {k: v.copy() for k, v in x.items()}
    y["tokens"][:, t + 1 :] += 3.0
    y["proprio"][:, t + 1 :] -= 2.0
    y["prev_actions"][:, t + 1 :] *= -1.0
    out = fn(y)
    for k in ("next_tokens", "action_tokens", "next_proprio"):
        assert _max_diff(out[k][:, : t + 1], base[k][:, : t + 1]) == 0.0, k
        assert _max_diff(out[k][:, t + 1 :], base[k][:, t + 1 :]) > 1e-3, k


def test_a_step_sees_all_its_own_tokens(setup):
    cfg, _, fn = setup
    x = _inputs(cfg)
    base = fn(x)
    y = {k: v.copy() for k, v in x.items()}
    # Only view 1 of step 1 (random: a constant shift would vanish in the input LayerNorm).
    y["tokens"][:, 1, 1] += np.random.default_rng(1).standard_normal(y["tokens"][:, 1, 1].shape)
    out = fn(y)
    # View 0 tokens, proprio and the action token of step 1 all change; step 0 does not.
    assert _max_diff(out["next_tokens"][:, 1, 0], base["next_tokens"][:, 1, 0]) > 1e-4
    assert _max_diff(out["action_token"][:, 1], base["action_token"][:, 1]) > 1e-4
    assert _max_diff(out["next_proprio"][:, 1], base["next_proprio"][:, 1]) > 1e-4
    assert _max_diff(out["next_tokens"][:, 0], base["next_tokens"][:, 0]) == 0.0
    y["proprio"][:, 1] += 1.0
    y["prev_actions"][:, 1] += 1.0
    out2 = fn(y)
    assert _max_diff(out2["next_tokens"][:, 1, 0], out["next_tokens"][:, 1, 0]) > 1e-4


def test_language_reaches_every_step(setup):
    cfg, _, fn = setup
    x = _inputs(cfg)
    base = fn(x)
    y = dict(x, language_emb=x["language_emb"] + 1.0)
    out = fn(y)
    for s in range(H):
        assert _max_diff(out["action_token"][:, s], base["action_token"][:, s]) > 1e-4


def test_invalid_views_and_steps_are_removed(setup):
    cfg, _, fn = setup
    x = _inputs(cfg)
    x["step_valid"][0, 0] = False  # a step before the episode start
    x["view_valid"][1, :, 1] = False  # no wrist camera
    base = fn(x)
    y = {k: v.copy() for k, v in x.items()}
    y["tokens"][0, 0] += 5.0  # the invalid leading step of sample 0
    y["proprio"][0, 0] += 5.0
    y["tokens"][1, :, 1] += np.random.default_rng(2).standard_normal(y["tokens"][1, :, 1].shape)
    out = fn(y)
    for k in ("next_tokens", "action_token", "next_proprio"):
        assert _max_diff(out[k], base[k]) == 0.0, k
    assert float(jnp.abs(base["next_tokens"][0, 0]).max()) == 0.0
    assert float(jnp.abs(base["next_tokens"][1, :, 1]).max()) == 0.0
    assert float(jnp.abs(base["action_tokens"][1, :, 1]).max()) == 0.0


def test_leading_padding_equals_a_shorter_window(setup):
    """[pad, a, b] gives a and b the outputs of [a, b]: the policy's filling window."""
    cfg, _, fn = setup
    x = _inputs(cfg)
    x["step_valid"][:, 0] = False
    padded = fn(x)
    short = fn(
        {k: (v[:, 1:] if k not in ("language_emb", "language_mask") else v) for k, v in x.items()}
    )
    for k in ("next_tokens", "action_token", "next_proprio"):
        assert _max_diff(padded[k][:, 1:], short[k]) < 1e-5, k


def test_prefix_split_equals_one_joint_sequence(setup):
    """Language run alone then steps against its K/V == one pass over [language | steps]
    with the mask derived from step ids (language -1): so language queries see only
    language, exactly as in the reference's single sequence."""
    cfg, params, fn = setup
    if cfg.predictor.language_mode != "prefix":
        pytest.skip("prefix mode only")
    x = _inputs(cfg)
    split = fn(x)

    def joint(mod, tokens, proprio, prev_actions, language_emb, language_mask, **_):
        g = mod.config
        b = tokens.shape[0]
        sv, vv = jnp.ones((b, H), bool), jnp.ones((b, H, V), bool)
        xs, keep = mod.embed_steps(tokens, proprio, prev_actions, sv, vv)
        lang = mod.language(language_emb, language_mask)
        xj = jnp.concatenate([lang, xs], axis=1)
        keep_j = jnp.concatenate([jnp.ones((b, 5), bool), keep], axis=1)
        pos = jnp.concatenate(
            [rope.language_positions(5, V), rope.sequence_positions(H, V, g.grid, 1)]
        )
        steps = jnp.concatenate(
            [jnp.full((5,), -1), jnp.repeat(jnp.arange(H), g.tokens_per_step)]
        ).astype(jnp.int32)
        cos, sin = mod._rope(pos)
        y, _, _ = mod._run(xj, cos, sin, steps, keep_j, None, None)
        return mod.heads(y[:, 5:], sv, vv)

    joint_out = jax.jit(lambda p, inp: Predictor(cfg).apply(p, **inp, method=joint))(
        {"params": params}, x
    )
    for k in ("next_tokens", "action_token", "next_proprio"):
        assert _max_diff(joint_out[k], split[k]) < 1e-5, k


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="heads"):
        gam.PredictorConfig(width=100, heads=16)
    with pytest.raises(ValueError, match="language_mode"):
        gam.PredictorConfig(language_mode="film")
    with pytest.raises(ValueError, match="num_register_tokens"):
        gam.get_config("gam-small").replace(
            predictor=dataclasses.replace(gam.PredictorConfig(), num_register_tokens=4)
        )
    with pytest.raises(ValueError, match="split_layer"):
        gam.get_config("gam-small").replace(
            backbone=gam.get_config("gam-small").backbone.replace(split_layer=5)
        )


@pytest.mark.parametrize(
    "field,key", [("prev_action_input", "prev_actions"), ("proprio_input", "proprio")]
)
def test_an_input_switched_off_is_ignored_and_only_that_one(field, key):
    """``GAMConfig.<field>=False``: the outputs do not change with that input (zeroed inside
    the predictor, so training and the policy's steps agree) but still do with the other."""
    base = _config()
    other = "proprio" if key == "prev_actions" else "prev_actions"
    outs = {}
    for on in (True, False):
        cfg = base.replace(**{field: on})
        params = _params(cfg)
        fn = jax.jit(
            lambda x, cfg=cfg, params=params: Predictor(cfg).apply({"params": params}, **x)
        )
        x = _inputs(cfg)
        changed = dict(x, **{key: x[key] + 1.0})
        moved = dict(x, **{other: x[other] + 1.0})
        a, b, c = fn(x), fn(changed), fn(moved)
        outs[on] = max(float(jnp.abs(a[k] - b[k]).max()) for k in ("next_tokens", "action_tokens"))
        assert float(jnp.abs(a["action_tokens"] - c["action_tokens"]).max()) > 1e-3
        if not on:  # the same as feeding zeros to the model with the input on
            ref_cfg = base
            zero = dict(x, **{key: np.zeros_like(x[key])})
            ref = Predictor(ref_cfg).apply({"params": params}, **zero)
            np.testing.assert_allclose(a["action_tokens"], ref["action_tokens"], atol=1e-6)
    assert outs[True] > 1e-3 and outs[False] == 0.0, outs
