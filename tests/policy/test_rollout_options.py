"""The reference evaluator's rollout options of PolicyConfig, each against a hand-built
computation from the model's own GAM functions (fp32, tiny gam-small, H = 2).

Every test also checks that its option changes the actions (so ignoring it would fail).
The hand-built side is jitted once per shape and shared (compiles dominate the time).
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.models import gam
from gam_jax.policy import Policy, PolicyConfig
from gam_jax.policy.policy import REFERENCE_ROLLOUT, reference_prompt
from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS, S, config_and_params, fake_t5

N, HIST, C = 2, 2, 4
VIEWS = np.array([[True, True], [True, False]])  # env 1 has lost its wrist camera


class Encoder:
    """A deterministic stand-in for T5 that records the texts it was given."""

    def __init__(self):
        self.calls: list[list[str]] = []

    def __call__(self, texts):
        self.calls.append(list(texts))
        return fake_t5(texts)


@pytest.fixture(scope="module")
def setup():
    cfg, params = config_and_params(history=HIST, chunk=C)
    assert cfg.deep_causal_mask and cfg.history == HIST
    return cfg, params


@pytest.fixture(scope="module")
def fns(setup):
    """Jitted GAM functions of the causal (model config) and the open deep pass."""
    cfg, _ = setup
    causal, open_ = gam.GAM(cfg), gam.GAM(cfg.replace(deep_causal_mask=False))
    return {
        "encode": jax.jit(causal.encode),
        "forward_causal": jax.jit(causal.forward),
        "forward_open": jax.jit(open_.forward),
        "predict": jax.jit(open_.predict),
        "decode_open": jax.jit(functools.partial(_decode, open_)),
    }


def _policy(setup, encoder, **options):
    cfg, params = setup
    return Policy(
        cfg,
        params,
        ACTION_STATS,
        PROPRIO_STATS,
        language_encoder=encoder,
        policy_config=PolicyConfig(num_envs=N, **options),
    )


def _episode(steps, seed=0):
    rng = np.random.default_rng(seed)
    return [
        {
            "images": rng.integers(0, 256, (N, 2, S, S, 3), dtype=np.uint8),
            "proprio": rng.uniform(-1, 3, (N, 7)).astype(np.float32),
            "view_mask": VIEWS,
        }
        for _ in range(steps)
    ]


def _window(fns, params, episode, prev, t, pad_to=None):
    """Window of steps max(0, t+1-H) .. t: tokens, proprio, previous chunks, views and
    step_valid; left-padded to ``pad_to`` steps with step_valid False (the data's layout
    at an episode start) so one compiled forward serves every t."""
    win = slice(max(0, t + 1 - HIST), t + 1)
    obs = episode[win]
    n = len(obs)
    pad = 0 if pad_to is None else pad_to - n

    def stack(xs):
        x = np.stack(xs, 1)
        return np.concatenate([np.zeros_like(x[:, :1]).repeat(pad, 1), x], 1)

    images = stack([o["images"] for o in obs])
    return {
        "tokens": fns["encode"](params, jnp.asarray(images)),
        "proprio": jnp.asarray(stack([PROPRIO_STATS.normalize(o["proprio"]) for o in obs])),
        "prev": jnp.asarray(stack(prev[win])),
        "views": jnp.asarray(np.broadcast_to(VIEWS[:, None], (N, n + pad, 2))),
        "step_valid": jnp.asarray(np.broadcast_to(np.arange(n + pad) >= pad, (N, n + pad))),
    }


def _forward_newest(forward, params, w, lang, prev=None):
    """GAM.forward (the training path) on a window -> refine chunk of its newest step."""
    prev = w["prev"] if prev is None else prev
    out = forward(params, w["tokens"], w["proprio"], prev, *lang, w["step_valid"], w["views"])
    return np.asarray(out["actions_refine"][:, -1])


TEXTS = ["LIVING_ROOM_SCENE2_put_the_black_bowl_on_the_plate_demo", "  Open the Drawer, please! "]
PROMPTS = ["put the black bowl on the plate", "open the drawer please"]


def test_reference_prompt_strings():
    for raw, want in [
        *zip(TEXTS, PROMPTS, strict=True),
        ("KITCHEN_SCENE10_turn_on_the_stove", "turn on the stove"),
        ("pick up the alphabet soup and place it in the basket", None),
        ("Put the café mug\non the plate.", "put the caf mug on the plate"),
        ("scene1_push_demo_now", "scene1 push demo now"),  # prefix is upper-case only
        (" ?! ", "perform the task"),
        ("", "perform the task"),
    ]:
        assert reference_prompt(raw) == (raw if want is None else want), raw


def test_prompt_normalization(setup):
    """'reference': T5 gets the hand-normalised strings; the actions equal those of the
    default policy reset with those strings, and differ from the raw strings'."""
    obs = _episode(1)[0]
    enc = Encoder()
    ref = _policy(setup, enc, prompt_normalization="reference")
    ref.reset(TEXTS)
    assert enc.calls[-1] == PROMPTS and ref.prompts == PROMPTS
    got = ref.act(obs)
    ours = _policy(setup, enc)
    ours.reset(PROMPTS)
    assert enc.calls[-1] == PROMPTS
    np.testing.assert_allclose(got, ours.act(obs), rtol=0, atol=1e-6)
    ours.reset(TEXTS)
    assert enc.calls[-1] == TEXTS  # the default passes the instruction as given
    assert np.abs(got - ours.act(obs)).max() > 1e-4


def test_deep_pass_without_causal_mask(setup, fns):
    """deep_causal_mask=False == GAM.forward of a non-causal model config on the window,
    while the window fills and slides; the causal forward differs once H = 2."""
    _, params = setup
    enc = Encoder()
    lang = tuple(jnp.asarray(x) for x in enc(PROMPTS))
    policy = _policy(setup, enc, deep_causal_mask=False)
    assert policy.model.config.deep_causal_mask is False and policy.config.deep_causal_mask
    policy.reset(PROMPTS)
    episode = _episode(3, seed=1)
    prev = [np.zeros((N, C, 7), np.float32)]
    errors = []
    for t, obs in enumerate(episode):
        raw = policy.act(obs)
        norm = policy.last_actions_normalized
        w = _window(fns, params, episode, prev, t, pad_to=HIST)
        want = _forward_newest(fns["forward_open"], params, w, lang)
        errors.append(float(np.abs(norm - want).max()))
        np.testing.assert_allclose(raw, ACTION_STATS.denormalize(want), rtol=1e-4, atol=1e-4)
        if t >= 1:
            masked = _forward_newest(fns["forward_causal"], params, w, lang)
            assert np.abs(masked - want).max() > 1e-4, t
        prev.append(norm)
    assert max(errors) <= 1e-5, errors


def _as_run(chunk):
    """What a robot runs: the gripper thresholded at 0.5 (as the reference records it)."""
    a = np.array(chunk, np.float32)
    a[..., -1] = (a[..., -1] > 0.5).astype(np.float32)
    a[..., :3] += 0.05  # and the arm not quite where the policy asked
    return a


def test_prev_action_from_executed(setup, fns):
    """prev_action='executed': the next step's previous chunk is the normalised last C
    executed actions (zero-chunk front while fewer than C ran), == GAM.forward with
    that history; the predicted-chunk history gives other actions."""
    _, params = setup
    enc = Encoder()
    lang = tuple(jnp.asarray(x) for x in enc(PROMPTS))
    policy = _policy(setup, enc, prev_action="executed")
    policy.reset(PROMPTS)
    episode = _episode(3, seed=2)
    ran = [2, C, C]  # a chunk cut short, then whole ones
    zero = np.zeros((N, C, 7), np.float32)
    prev, predicted, executed = [zero], [zero], zero
    errors = []
    for t, obs in enumerate(episode):
        raw = policy.act(obs)
        w = _window(fns, params, episode, prev, t, pad_to=HIST)
        want = _forward_newest(fns["forward_causal"], params, w, lang)
        errors.append(float(np.abs(policy.last_actions_normalized - want).max()))
        if t >= 1:  # the default history: the predicted chunks
            ours = _window(fns, params, episode, predicted, t, pad_to=HIST)["prev"]
            ours = _forward_newest(fns["forward_causal"], params, w, lang, prev=ours)
            assert np.abs(ours - want).max() > 1e-4, t
        with pytest.raises(RuntimeError, match="observe_executed"):
            policy.act(obs)
        run = _as_run(raw[:, : ran[t]])
        policy.observe_executed(run)
        # By hand: the reference's re-normalised executed actions, the latest C of them.
        executed = np.concatenate([executed, ACTION_STATS.normalize(run)], 1)[:, -C:]
        prev.append(executed)
        predicted.append(policy.last_actions_normalized)
    assert max(errors) <= 1e-5, errors
    assert np.abs(prev[1][:, :2]).max() == 0.0 and np.abs(prev[1][:, 2:]).max() > 0.1
    policy.act(episode[0])
    with pytest.raises(ValueError, match=r"expected \(N=2, K, 7\) with 1 <= K <= C=4"):
        policy.observe_executed(np.zeros((N, C + 1, 7)))
    policy.reset(PROMPTS)
    with pytest.raises(RuntimeError, match=r"call act\(\) first"):
        policy.observe_executed(zero)


def _decode(model, params, tokens, action_tokens, views):
    """Deep pass + action head on k valid steps -> (N, k, C, A)."""
    k = tokens.shape[1]
    dec = model.decode(params, tokens, action_tokens, jnp.ones((N, k), bool), views)
    return model.actions(params, dec["refined_tokens"], views)


def _extended_by_hand(fns, params, w, lang, horizon):
    """The reference's autoregressive extension, from GAM.predict / decode / actions on
    explicit, unpadded windows (language recomputed each call, no caches)."""
    tok, prop, prev = w["tokens"], w["proprio"], w["prev"]
    n = tok.shape[1]
    views = lambda k: jnp.broadcast_to(w["views"][:, :1], (N, k, 2))  # noqa: E731
    ones = lambda k: jnp.ones((N, k), bool)  # noqa: E731
    out = fns["predict"](params, tok, prop, prev, *lang, ones(n), views(n))
    seq_tok, seq_act, seq_prop = out["next_tokens"], out["action_tokens"], out["next_proprio"]
    while seq_tok.shape[1] < horizon:
        k = seq_tok.shape[1]
        last = fns["decode_open"](params, seq_tok, seq_act, views(k))[:, -1:]
        tok = jnp.concatenate([tok, seq_tok[:, -1:]], 1)[:, -HIST:]
        prop = jnp.concatenate([prop, seq_prop[:, -1:]], 1)[:, -HIST:]
        prev = jnp.concatenate([prev, last], 1)[:, -HIST:]
        m = tok.shape[1]
        out = fns["predict"](params, tok, prop, prev, *lang, ones(m), views(m))
        seq_tok = jnp.concatenate([seq_tok, out["next_tokens"][:, -1:]], 1)
        seq_act = jnp.concatenate([seq_act, out["action_tokens"][:, -1:]], 1)
        seq_prop = jnp.concatenate([seq_prop, out["next_proprio"][:, -1:]], 1)
    return np.asarray(fns["decode_open"](params, seq_tok, seq_act, views(horizon))[:, n - 1])


@pytest.mark.slow  # ~75 s of CPU: compiles the extension branches and each step
def test_decode_horizon_extends_the_window(setup, fns):
    """decode_horizon=3 with H=2 (open deep pass): windows of 1 and 2 steps are extended
    by 2 and 1 imagined steps (the predictor window sliding past the observed steps) ==
    the hand-built extension; without it the actions differ."""
    cfg, params = setup
    assert _policy(setup, Encoder(), decode_horizon="full").decode_horizon == cfg.history
    assert PolicyConfig(**REFERENCE_ROLLOUT).decode_horizon == "full"
    enc = Encoder()
    lang = tuple(jnp.asarray(x) for x in enc(PROMPTS))
    policy = _policy(setup, enc, deep_causal_mask=False, decode_horizon=HIST + 1)
    policy.reset(PROMPTS)
    episode = _episode(3, seed=3)
    prev = [np.zeros((N, C, 7), np.float32)]
    errors = []
    for t, obs in enumerate(episode):
        policy.act(obs)
        norm = policy.last_actions_normalized
        want = _extended_by_hand(fns, params, _window(fns, params, episode, prev, t), lang, 3)
        errors.append(float(np.abs(norm - want).max()))
        w = _window(fns, params, episode, prev, t, pad_to=HIST)
        plain = _forward_newest(fns["forward_open"], params, w, lang)
        assert np.abs(plain - want).max() > 1e-4, t
        prev.append(norm)
    assert max(errors) <= 1e-5, errors


def test_rollout_options_validated(setup):
    for field, bad in [
        ("prompt_normalization", "lower"),
        ("deep_causal_mask", 0),
        ("prev_action", "true"),
        ("decode_horizon", 0),
        ("decode_horizon", "all"),
    ]:
        with pytest.raises(ValueError, match=f"PolicyConfig.{field}"):
            PolicyConfig(**{field: bad})
    policy = _policy(setup, Encoder()).with_options(**REFERENCE_ROLLOUT)
    assert dataclasses.asdict(policy.policy_config) == dataclasses.asdict(
        PolicyConfig(num_envs=N, **REFERENCE_ROLLOUT)
    )
    assert policy.model.config.deep_causal_mask is False
