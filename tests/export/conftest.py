"""Shared setup of the export tests: one tiny GAM policy, its JAX rollout, its exports.

gam-small at 28 px (as tests/policy/tiny.py) with the DA3 part taken from the
``depth_anything_3`` package's network (random weights perturbed so LayerScale, norms and
position embedding are non-trivial) and random predictor / action-head params with
non-trivial norms and LayerScales, so a swapped or dropped scale shows in the parity
numbers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

N = 2  # environments
STEPS = 5  # the window (H = 2) fills, then slides three times
TEXTS = ["put the bowl on the plate", "open the drawer"]


def language(texts):
    """A deterministic stand-in for T5: (n, L, E) states, the last three tokens padded."""
    from tests.policy.tiny import E, L

    emb = np.stack(
        [np.random.default_rng(sum(map(ord, t))).standard_normal((L, E)) for t in texts]
    ).astype(np.float32)
    mask = np.ones((len(texts), L), bool)
    mask[:, -3:] = False
    return emb, mask


def observations(seed: int = 0):
    """STEPS observations; env 1 loses its wrist view at steps 1, 3 and its external view
    at step 2 (so the reference camera token moves to slot 1 of that step's window)."""
    from tests.policy.tiny import S

    rng = np.random.default_rng(seed)
    views = {1: [True, False], 2: [False, True], 3: [True, False]}
    return [
        {
            "images": rng.integers(0, 256, (N, 2, S, S, 3), dtype=np.uint8),
            "proprio": rng.uniform(-1, 3, (N, 7)).astype(np.float32),
            "view_mask": np.array([[True, True], views.get(t, [True, True])]),
        }
        for t in range(STEPS)
    ]


def random_heads(cfg, seed: int = 0) -> dict:
    """Predictor and action-head params filled on the host (no init to compile): kernels
    N(0, 1/fan_in), LayerScales in [0.3, 0.8], norm scales 1 + N(0, 0.2^2), biases and
    embeddings N(0, 0.1^2) / N(0, 0.3^2): every parameter matters to the output."""
    from gam_jax.models import gam

    rng = np.random.default_rng(seed)

    def fill(path, leaf):
        name = jax.tree_util.keystr(path)
        shape = leaf.shape
        if name.endswith("['kernel']"):
            x = rng.standard_normal(shape) / np.sqrt(shape[0])
        elif name.endswith("['gamma']"):
            x = 0.3 + 0.5 * rng.random(shape)
        elif name.endswith("['scale']"):
            x = 1.0 + 0.2 * rng.standard_normal(shape)
        elif name.endswith("['bias']"):
            x = 0.1 * rng.standard_normal(shape)
        else:  # type / position / chunk embeddings
            x = 0.3 * rng.standard_normal(shape)
        return jnp.asarray(x, leaf.dtype)

    return jax.tree_util.tree_map_with_path(fill, gam.GAM(cfg).head_param_shapes())


def tiny_config(history: int = 2, chunk: int = 4):
    """gam-small at S px with language (L, E) of tests/policy/tiny.py."""
    import dataclasses

    from gam_jax.models import gam
    from tests.policy.tiny import E, L, S

    cfg = gam.get_config("gam-small", image_size=S, history=history, chunk=chunk)
    return cfg.replace(predictor=dataclasses.replace(cfg.predictor, language_len=L, language_dim=E))


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """(cfg, params, policy dir RUN/policy_7, package DA3 state dict, its cam_* tensors)."""
    pytest.importorskip("torch")
    pytest.importorskip("depth_anything_3")
    from gam_jax.policy import save_policy
    from gam_jax.weights.da3 import load_da3
    from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS
    from tests.reference.da3_torch import reference_state_dict

    cfg = tiny_config()
    sd = reference_state_dict("da3-small")
    params = {"da3": load_da3(sd)[0], **random_heads(cfg)}
    run = tmp_path_factory.mktemp("run")
    policy = save_policy(
        run / "policy_7", cfg, params, ACTION_STATS, PROPRIO_STATS, t5="t5-test", tokenizer="bytes"
    )
    cam = {k: v for k, v in sd.items() if k.startswith(("cam_enc.", "cam_dec."))}
    return cfg, params, policy, sd, cam


@pytest.fixture(scope="session")
def rollout(tiny):
    """The JAX Policy on :func:`observations`: per step normalised and raw actions, and
    the predicted depth / confidence of the newest step (N, V, S, S)."""
    from gam_jax.models import gam
    from gam_jax.policy import Policy, PolicyConfig
    from tests.policy.tiny import ACTION_STATS, PROPRIO_STATS

    cfg, params, _, _, _ = tiny
    policy = Policy(
        cfg, params, ACTION_STATS, PROPRIO_STATS, language_encoder=language,
        policy_config=PolicyConfig(num_envs=N),
    )  # fmt: skip
    model = gam.GAM(cfg)

    @jax.jit
    def depth(state, slot):
        h = state["tokens"].shape[1]
        valid = jnp.broadcast_to(jnp.arange(h) <= slot, state["view"].shape[:2])
        dec = model.decode(
            params, state["pred_tokens"], state["pred_action"], valid, state["view"], depth=True
        )
        pick = lambda x: jax.lax.dynamic_index_in_dim(x, slot, axis=1, keepdims=False)
        return pick(dec["depth"]), pick(dec["depth_conf"])

    policy.reset(TEXTS)
    out = {"norm": [], "raw": [], "depth": [], "conf": []}
    for t, obs in enumerate(observations()):
        out["raw"].append(policy.act(obs))
        out["norm"].append(policy.last_actions_normalized)
        d, c = depth(policy._state, min(t, policy.history - 1))
        out["depth"].append(np.asarray(d))
        out["conf"].append(np.asarray(c))
    return {k: np.stack(v) for k, v in out.items()}


@pytest.fixture(scope="session")
def torch_export(tiny, tmp_path_factory):
    """``torch`` export (float32) of the tiny policy's run directory."""
    from gam_jax.export import export

    out = tmp_path_factory.mktemp("exports") / "torch"
    export(tiny[2].parent, "torch", out)
    return out


def rel_err(ours, ref) -> float:
    """max |ours - ref| / max |ref|."""
    ours, ref = np.asarray(ours, np.float64), np.asarray(ref, np.float64)
    assert ours.shape == ref.shape, (ours.shape, ref.shape)
    return float(np.abs(ours - ref).max() / max(np.abs(ref).max(), 1e-30))
