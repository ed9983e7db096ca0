"""Helpers of the export tests: the tiny GAM, its observations and rollouts.

The tiny policy (tests/export/conftest.py) is gam-small at 28 px (as tests/policy/tiny.py)
with the DA3 part taken from the ``depth_anything_3`` package's network (random weights
perturbed so LayerScale, norms and position embedding are non-trivial) and random
predictor / action-head params with non-trivial norms and LayerScales
(:func:`random_params`), so a swapped or dropped scale shows in the parity numbers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

N = 2  # environments
STEPS = 5  # the window (H = 2) fills, then slides three times
TEXTS = ["put the bowl on the plate", "open the drawer"]


def language(texts, length: int | None = None, dim: int | None = None):
    """A deterministic stand-in for T5: (n, L, E) states, the last three tokens padded."""
    from tests.policy.tiny import E, L

    length, dim = length or L, dim or E
    emb = np.stack(
        [np.random.default_rng(sum(map(ord, t))).standard_normal((length, dim)) for t in texts]
    ).astype(np.float32)
    mask = np.ones((len(texts), length), bool)
    mask[:, -3:] = False
    return emb, mask


def observations(seed: int = 0, steps: int = STEPS, image_size: int | None = None):
    """``steps`` observations for N = 2 environments; env 1 loses its wrist view at steps
    1, 3 and its external view at step 2 (the reference camera token moves to slot 1)."""
    from tests.policy.tiny import S

    s = image_size or S
    rng = np.random.default_rng(seed)
    views = {1: [True, False], 2: [False, True], 3: [True, False]}
    return [
        {
            "images": rng.integers(0, 256, (N, 2, s, s, 3), dtype=np.uint8),
            "proprio": rng.uniform(-1, 3, (N, 7)).astype(np.float32),
            "view_mask": np.array([[True, True], views.get(t, [True, True])]),
        }
        for t in range(steps)
    ]


def jax_rollout(cfg, params, obs, lang) -> dict:
    """gam_jax's Policy on ``obs`` after ``reset(TEXTS)`` (``lang``: the T5 stand-in): per
    step normalised and raw actions, and the predicted depth / confidence of the newest
    step (N, V, S, S), from the deep pass the policy ran (``GAM.decode(depth=True)`` on
    its state)."""
    from gam_jax.models import gam
    from gam_jax.policy import Policy, PolicyConfig
    from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS

    policy = Policy(
        cfg, params, ACTION_STATS, PROPRIO_STATS, language_encoder=lang,
        policy_config=PolicyConfig(num_envs=N),
    )  # fmt: skip
    model = gam.GAM(cfg)

    @jax.jit
    def depth(params, state, slot):  # params as an argument: no giant constants to fold
        h = state["tokens"].shape[1]
        valid = jnp.broadcast_to(jnp.arange(h) <= slot, state["view"].shape[:2])
        dec = model.decode(
            params, state["pred_tokens"], state["pred_action"], valid, state["view"], depth=True
        )
        pick = lambda x: jax.lax.dynamic_index_in_dim(x, slot, axis=1, keepdims=False)
        return pick(dec["depth"]), pick(dec["depth_conf"])

    policy.reset(TEXTS)
    out = {"norm": [], "raw": [], "depth": [], "conf": []}
    for t, o in enumerate(obs):
        out["raw"].append(policy.act(o))
        out["norm"].append(policy.last_actions_normalized)
        d, c = depth(params, policy._state, min(t, policy.history - 1))
        out["depth"].append(np.asarray(d))
        out["conf"].append(np.asarray(c))
    return {k: np.stack(v) for k, v in out.items()}


def runtime_rollout(policy, obs, lang) -> dict:
    """The exported runtime on the same sequence; same keys as :func:`jax_rollout`."""
    policy.reset(*lang(TEXTS))
    out = {"norm": [], "raw": [], "depth": [], "conf": []}
    for o in obs:
        out["raw"].append(policy.act(o))
        out["norm"].append(policy.last_actions_normalized)
        d, c = policy.depth()
        out["depth"].append(d)
        out["conf"].append(c)
    return {k: np.stack(v) for k, v in out.items()}


def random_params(shapes, seed: int = 0) -> dict:
    """Params filled on the host from a ShapeDtypeStruct tree (no init to compile): kernels
    N(0, 1/fan_in), LayerScales in [0.3, 0.8], norm scales 1 + N(0, 0.2^2), biases and
    embeddings / tokens N(0, 0.1^2) / N(0, 0.3^2): every parameter matters to the output."""
    rng = np.random.default_rng(seed)

    def fill(path, leaf):
        name = jax.tree_util.keystr(path)
        shape = leaf.shape
        if name.endswith("['kernel']"):
            fan_in = int(np.prod(shape[:-1]))
            x = rng.standard_normal(shape, np.float32) / np.float32(np.sqrt(fan_in))
        elif name.endswith(("['ls1']", "['ls2']")):
            x = 0.3 + 0.5 * rng.random(shape, np.float32)
        elif name.endswith("['gamma']"):
            x = 0.3 + 0.5 * rng.random(shape, np.float32)
        elif name.endswith("['scale']"):
            x = 1.0 + 0.2 * rng.standard_normal(shape, np.float32)
        elif name.endswith("['bias']"):
            x = 0.1 * rng.standard_normal(shape, np.float32)
        else:  # type / position / chunk embeddings, cls / camera tokens
            x = 0.3 * rng.standard_normal(shape, np.float32)
        return jnp.asarray(x, leaf.dtype)

    return jax.tree_util.tree_map_with_path(fill, shapes)


def tiny_config(history: int = 2, chunk: int = 4):
    """gam-small at S px with language (L, E) of tests/policy/tiny.py."""
    import dataclasses

    from gam_jax.models import gam
    from tests.policy.tiny import E, L, S

    cfg = gam.get_config("gam-small", image_size=S, history=history, chunk=chunk)
    return cfg.replace(predictor=dataclasses.replace(cfg.predictor, language_len=L, language_dim=E))


def rel_err(ours, ref) -> float:
    """max |ours - ref| / max |ref|."""
    ours, ref = np.asarray(ours, np.float64), np.asarray(ref, np.float64)
    assert ours.shape == ref.shape, (ours.shape, ref.shape)
    return float(np.abs(ours - ref).max() / max(np.abs(ref).max(), 1e-30))
