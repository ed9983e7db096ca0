"""Training-memory options: remat policies, scan over the DA3 blocks, cheap frozen parts
(gam-small at 28 px, one context step)."""

import dataclasses

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.models import gam
from gam_jax.models.da3 import DA3Config, get_config, scan_segments, unstack_blocks
from gam_jax.models.da3.remat import remat
from gam_jax.utils.config import from_dict, to_dict

BF16 = jnp.bfloat16


def small_config(**backbone):
    cfg = gam.get_config("gam-small", image_size=28, history=1, chunk=4)
    pred = dataclasses.replace(cfg.predictor, language_len=6, language_dim=16)
    return cfg.replace(predictor=pred, backbone=cfg.backbone.replace(**backbone))


CFG = small_config()


def rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-30))


def flat(tree) -> np.ndarray:
    return np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree.leaves(tree)])


@pytest.fixture(scope="module")
def params():
    p = gam.init(CFG, jax.random.key(0))
    # Non-zero LayerScales: a fresh predictor block is the identity and would hide remat.
    return jax.tree_util.tree_map_with_path(
        lambda k, a: a + 0.1 if "gamma" in jax.tree_util.keystr(k) else a, p
    )


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(0)
    n, d = CFG.tokens_per_view, CFG.backbone.width
    return {
        "images": rng.integers(0, 256, (1, 2, 2, 28, 28, 3), dtype=np.uint8),
        "tokens": rng.standard_normal((1, 1, 2, n, d)).astype(np.float32),
        "action": rng.standard_normal((1, 1, 2, d)).astype(np.float32),
        "step_valid": np.ones((1, 1), bool),
        "view_valid": np.ones((1, 1, 2), bool),
    }


def test_remat_policy_names_and_old_bools():
    assert DA3Config(remat=True).remat == "full"
    assert DA3Config(remat=False).remat == "none"
    assert DA3Config(remat="dots_saveable").remat == "dots_saveable"
    assert gam.PredictorConfig(remat=True).remat == "full"
    with pytest.raises(ValueError, match="DA3Config.remat"):
        DA3Config(remat="some")
    with pytest.raises(ValueError, match="PredictorConfig.remat"):
        gam.PredictorConfig(remat="dots")
    # A config saved before the policy names (remat: false) loads as the default.
    old = to_dict(CFG)
    old["backbone"]["remat"] = False
    del old["backbone"]["scan"], old["predictor"]["remat"]
    assert from_dict(gam.GAMConfig, old) == CFG


def test_giant_scan_layout_and_labels():
    c = get_config("da3-giant")
    got = [(s.name, s.kinds, s.repeats) for s in scan_segments(c)]
    pair = ("local", "global")
    assert got == [
        ("scan_0_12", ("local",), 13),
        ("scan_13_13", ("global",), 1),
        ("scan_14_19", pair, 3),
        ("scan_20_27", pair, 4),
        ("scan_28_33", pair, 3),
        ("scan_34_39", pair, 3),
    ]
    cfg = gam.get_config("gam-giant")
    scfg = cfg.replace(backbone=cfg.backbone.replace(scan=True))
    shapes = gam.GAM(cfg).param_shapes()
    stacked = gam.GAM(scfg).param_shapes()
    bb = stacked["da3"]["backbone"]
    assert bb["scan_20_27"]["global"]["attn"]["qkv"]["kernel"].shape == (4, 1536, 4608)
    assert not any(k.startswith("blocks_") for k in bb)
    back = jax.eval_shape(lambda t: unstack_blocks(t, c), stacked["da3"])
    assert jax.tree.structure(back) == jax.tree.structure(shapes["da3"])
    assert jax.tree.leaves(back) == jax.tree.leaves(shapes["da3"])
    labels = gam.lr_labels(stacked, scfg)["da3"]["backbone"]
    assert set(jax.tree.leaves(labels["scan_0_12"])) == {"frozen"}
    for name in ("scan_13_13", "scan_14_19", "scan_34_39"):
        assert set(jax.tree.leaves(labels[name])) == {"backbone"}, name

    def trained(shapes, cfg):
        mask = jax.tree.leaves(gam.trainable_mask(shapes, cfg))
        return sum(
            np.prod(x.shape) for x, m in zip(jax.tree.leaves(shapes), mask, strict=True) if m
        )

    assert trained(stacked, scfg) == trained(shapes, cfg) == 982_412_046
    # A trainable boundary moved by freeze_blocks_before must fall on a stack start.
    later = gam.lr_labels(stacked, scfg.replace(freeze_blocks_before=20))["da3"]["backbone"]
    assert set(jax.tree.leaves(later["scan_14_19"])) == {"frozen"}
    assert set(jax.tree.leaves(later["scan_20_27"])) == {"backbone"}
    with pytest.raises(ValueError, match=r"scan_14_19 stacks blocks 14..19 .* \[0, 13, 14"):
        gam.lr_labels(stacked, scfg.replace(freeze_blocks_before=16))


def test_layout_mismatch_is_an_error(params, inputs):
    scan = gam.GAM(small_config(scan=True))
    with pytest.raises(ValueError, match="stack_blocks"):
        jax.eval_shape(scan.encode, params, inputs["images"])
    stacked = gam.stack_blocks(params, CFG)
    with pytest.raises(ValueError, match="unstack_blocks"):
        jax.eval_shape(gam.GAM(CFG).encode, stacked, inputs["images"])
    back = gam.unstack_blocks(stacked, CFG)
    assert jax.tree.structure(back) == jax.tree.structure(params)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(a, b)


def _deep(model, inputs, grad: bool):
    """The deep pass on 2 slots, or the value and gradient of a loss over its action
    readout and every out-layer feature (what the depth head reads), params frozen like
    gam.loss."""
    tok, act = inputs["tokens"], inputs["action"]
    n, d = tok.shape[-2:]

    def deep(p):
        p = gam.stop_frozen(p, model.config)
        out = model.da3.deep(
            p["da3"],
            tok.reshape(1, 2, n, d),
            extra_tokens=act.reshape(1, 2, 1, d),
            step_ids=np.zeros(2, np.int32),
            causal_global=True,
            split_layer=model.config.split_layer,
        )
        return out.normed[:, :, 1], out.features

    def loss(p):
        readout, feats = deep(p)
        return jnp.mean(readout**2) + sum(jnp.mean(f**2) for f in feats)

    return jax.jit(jax.value_and_grad(loss) if grad else deep)


def _scan_setup(params):
    scan_cfg = small_config(scan=True, remat="dots_saveable")
    stacked = gam.stack_blocks(params, scan_cfg)
    return gam.GAM(CFG), gam.GAM(scan_cfg), stacked


def test_scan_matches_unrolled(params, inputs):
    plain, scan, stacked = _scan_setup(params)
    # Shallow pass (the frozen encoder): one scan over blocks 0..3.
    tok = jax.jit(plain.encode)(params, inputs["images"])
    assert rel(jax.jit(scan.encode)(stacked, inputs["images"]), tok) <= 1e-6
    # Deep pass: 4 scans of a (local, global) pair, features collected after each.
    want, got = _deep(plain, inputs, False)(params), _deep(scan, inputs, False)(stacked)
    assert len(got[1]) == 4
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        assert rel(a, b) <= 1e-6


@pytest.mark.slow  # two gradient compiles (~1.5 min of CPU)
def test_scan_with_remat_gradients_match_unrolled(params, inputs):
    plain, scan, stacked = _scan_setup(params)
    loss, grads = _deep(plain, inputs, True)(params)
    loss_s, grads_s = _deep(scan, inputs, True)(stacked)  # remat inside the scan bodies
    assert abs(float(loss_s) - float(loss)) <= 1e-6 * abs(float(loss))
    grads_s = gam.unstack_blocks(grads_s, CFG)
    g = grads["da3"]["backbone"]
    assert float(jnp.abs(g["blocks_4"]["attn"]["qkv"]["kernel"]).max()) > 0
    assert float(jnp.abs(g["blocks_3"]["attn"]["qkv"]["kernel"]).max()) == 0  # frozen
    assert rel(flat(grads_s), flat(grads)) <= 1e-5


@pytest.mark.slow  # two gradient compiles of the predictor
def test_predictor_remat_keeps_params_and_values(params, inputs):
    cfg_r = CFG.replace(predictor=dataclasses.replace(CFG.predictor, remat="full"))
    plain, remat = gam.GAM(CFG), gam.GAM(cfg_r)
    assert remat.head_param_shapes() == plain.head_param_shapes()  # same names and shapes
    rng = np.random.default_rng(1)
    args = (
        inputs["tokens"],
        rng.standard_normal((1, 1, 7)).astype(np.float32),
        rng.standard_normal((1, 1, 4, 7)).astype(np.float32),
        rng.standard_normal((1, 6, 16)).astype(np.float32),
        np.array([[True] * 4 + [False] * 2]),
    )

    def f(model):
        def loss(p):
            out = model.predict(p, *args)
            return jnp.mean(out["next_tokens"] ** 2) + jnp.mean(out["action_token"] ** 2)

        return jax.jit(jax.value_and_grad(loss))(params)

    (l0, g0), (l1, g1) = f(plain), f(remat)
    assert abs(float(l1) - float(l0)) <= 1e-6 * abs(float(l0))
    assert float(jnp.abs(g0["predictor"]["blocks_0"]["ffn"]["w_up"]["kernel"]).max()) > 0
    assert rel(flat(g1["predictor"]), flat(g0["predictor"])) <= 1e-5


def _eqns(jaxpr):
    """Every equation of a jaxpr, sub-jaxprs (jit, scan, remat bodies) included."""
    for eqn in jaxpr.eqns:
        yield eqn
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            yield from _eqns(sub)


def _count(jaxpr, prim: str) -> int:
    return sum(eqn.primitive.name == prim for eqn in _eqns(jaxpr))


def test_frozen_head_passes_gradient_without_weight_gradients(params):
    """The DPT head is frozen: gradients reach its input features (the trained deep
    blocks), but no weight-gradient convolution is computed for it, in bf16 too."""
    da3 = gam.GAM(CFG).da3
    d = CFG.backbone.width
    feats = [jnp.asarray(np.random.default_rng(i).standard_normal((1, 2, 4, 2 * d)), jnp.float32)
             for i in range(4)]  # fmt: skip

    def loss(head, feats, model=da3):
        depth, _ = model.depth_head({"head": head}, feats, (28, 28))
        return jnp.mean(jnp.log(depth))

    head = params["da3"]["head"]
    frozen = jax.make_jaxpr(jax.grad(lambda f: loss(jax.lax.stop_gradient(head), f)))(feats)
    both = jax.make_jaxpr(jax.grad(loss, argnums=(0, 1)))(head, feats)
    forward = jax.make_jaxpr(loss)(head, feats)
    n_fwd = _count(forward.jaxpr, "conv_general_dilated")
    n_frozen = _count(frozen.jaxpr, "conv_general_dilated")
    n_both = _count(both.jaxpr, "conv_general_dilated")
    # Forward + input gradients only; with trainable weights, one more conv per layer.
    assert n_frozen <= 2 * n_fwd < n_both, (n_fwd, n_frozen, n_both)

    # bf16 params and compute (the trainer stores frozen params in bf16).
    bf = get_config("da3-small", head_dtype="bfloat16")
    da3_bf = gam.GAM(CFG.replace(backbone=bf)).da3
    head_bf = jax.tree.map(lambda a: a.astype(BF16), head)
    g32 = jax.jit(jax.value_and_grad(loss, argnums=1))(head, feats)
    gbf = jax.jit(jax.value_and_grad(lambda h, f: loss(h, f, da3_bf), argnums=1))(head_bf, feats)
    assert abs(float(gbf[0]) - float(g32[0])) <= 2e-2 * abs(float(g32[0])) + 1e-2
    assert np.isfinite(flat(gbf[1])).all()
    assert rel(flat(gbf[1]), flat(g32[1])) <= 0.1


def test_shallow_encoder_runs_in_bf16_from_bf16_params(params, inputs):
    cfg = small_config(dtype="bfloat16")
    model = gam.GAM(cfg)
    p_bf = {**params, "da3": jax.tree.map(lambda a: a.astype(BF16), params["da3"])}
    jaxpr = jax.make_jaxpr(model.encode)(p_bf, inputs["images"])

    dots = [e for e in _eqns(jaxpr.jaxpr) if e.primitive.name == "dot_general"]
    assert len(dots) > 4 * 6  # the blocks' matmuls are in sight
    # No fp32 matmul but the position-embedding resize of the (37, 37, D) table (fp32 on
    # purpose, once per call, independent of the batch).
    fp32 = [e for e in dots if any(v.aval.dtype == jnp.float32 for v in e.invars)]
    assert len(fp32) < len(dots) and all(
        CFG.backbone.pos_grid in e.invars[0].aval.shape for e in fp32
    ), [tuple(v.aval.shape for v in e.invars) for e in fp32]
    tok = jax.jit(model.encode)(p_bf, inputs["images"])
    ref = jax.jit(gam.GAM(CFG).encode)(params, inputs["images"])
    assert rel(tok, ref) <= 5e-2


def test_remat_lowers_compiled_temporaries():
    """On CPU a plain jax.checkpoint per block leaves XLA's temporaries unchanged (it
    merges or hoists the recomputation); remat() pins it after the cotangent."""

    def block(w, x):
        h = jnp.tanh(x @ w[0])  # (512, 1024): the activation remat should not keep
        return x + jax.nn.softmax(h @ h.T, axis=-1) @ h @ w[1]

    def temp_bytes(blk) -> int:
        def loss(ws, x):
            for w in ws:
                x = blk(w, x)
            return jnp.sum(x**2)

        ws = [(jnp.zeros((128, 1024)), jnp.zeros((1024, 128)))] * 6
        grad = jax.jit(jax.grad(loss)).lower(ws, jnp.zeros((512, 128))).compile()
        return grad.memory_analysis().temp_size_in_bytes

    none = temp_bytes(block)
    assert temp_bytes(remat(block, "full")) < 0.5 * none
    assert temp_bytes(remat(block, "dots_saveable")) < none
