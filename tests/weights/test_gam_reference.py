"""Reference GAM training-checkpoint import/export (gam-small, random params).

The expected layouts come from the reference modules themselves: the student encoder's
key -> shape manifest (data/gam_reference_student_da3_small.json.gz) and the predictor /
action-head state dicts of tests/models/gam/data/reference_outputs.npz were written by
instantiating the reference classes (tests/models/gam/data/make_reference_fixture.py).
"""

import dataclasses
import gzip
import json
from pathlib import Path

import jax
import numpy as np
import pytest
import torch
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from gam_jax.models import gam
from gam_jax.normalization import NormStats
from gam_jax.weights import gam_reference as gr
from gam_jax.weights import params_io
from tests.reference.da3_torch import reference_state_dict

HERE = Path(__file__).parent
LAYOUT = json.loads(gzip.open(HERE / "data" / "gam_reference_student_da3_small.json.gz").read())
FIXTURE = np.load(HERE.parent / "models" / "gam" / "data" / "reference_outputs.npz")


def _stats(seed, dim=7, gripper_raw=True):
    rng = np.random.default_rng(seed)
    q01 = rng.uniform(-2, -0.5, dim)
    mask = np.ones(dim, bool)
    mask[-1] = not gripper_raw
    return NormStats(q01, q01 + rng.uniform(0.5, 3, dim), mask)


@pytest.fixture(scope="module")
def model():
    cfg = gam.get_config("gam-small")  # 224 px: the manifest's patch grid
    rng = np.random.default_rng(0)
    params = gam.init(cfg, jax.random.key(1))
    # Random values everywhere (LayerScale zeros / norm ones would hide a swap).
    params = jax.tree_util.tree_map(
        lambda x: np.asarray(rng.standard_normal(x.shape), np.float32), params
    )
    cam = {
        "da3_model.model." + k: v
        for k, v in reference_state_dict("da3-small").items()
        if k.startswith(("cam_enc.", "cam_dec."))
    }
    return cfg, params, cam


def _assert_same(a, b):
    la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves_with_path(b)
    assert [p for p, _ in la] == [p for p, _ in lb]
    for (p, x), (_, y) in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=str(p))


def test_layout_matches_the_reference_modules(model):
    cfg, params, cam = model
    ckpt = gr.to_checkpoint(params, cfg, {"libero": _stats(0)}, extra_student_da3=cam)
    student = {k: list(v.shape) for k, v in ckpt["student_da3"].items()}
    assert student == LAYOUT  # every key and shape of DA3GiantEncoder.state_dict()
    assert {
        "student_da3", "future_predictor", "action_head", "action_normalizer",
        "proprio_normalizer", "config", "text_conditioner_proj", "train_steps",
    } <= set(ckpt)  # fmt: skip
    # Predictor / head: same key sets as the reference modules (tiny fixture config).
    tiny = gam.get_config("gam-small", image_size=28, chunk=4).replace(
        backbone=gam.get_config("gam-small").backbone.replace(width=32, heads=1),
        predictor=gam.PredictorConfig(
            width=32, depth=2, heads=2, ffn_hidden=64, language_len=6, language_dim=8
        ),
        action_head=gam.ActionHeadConfig(hidden=24),
    )
    shapes = gam.GAM(tiny).head_param_shapes()
    zeros = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, np.float32), shapes)
    for part, prefix, export in (
        ("predictor", "concat/sd/", gr.predictor_state_dict),
        ("action_head", "head_learned/sd/", gr.action_head_state_dict),
    ):
        ref = {k[len(prefix) :]: FIXTURE[k].shape for k in FIXTURE.files if k.startswith(prefix)}
        ours = {k: v.shape for k, v in export(zeros[part], tiny).items()}
        assert ours == ref, part


def test_round_trip_through_a_pt_file(model, tmp_path):
    cfg, params, cam = model
    stats = {"libero_spatial": _stats(1), "libero_goal": _stats(2)}
    pstats = {
        "libero_spatial": _stats(3, gripper_raw=False),
        "libero_goal": _stats(4, gripper_raw=False),
    }
    ema = jax.tree_util.tree_map(lambda x: x * 0.5, params)
    path = tmp_path / "0001000.pt"
    torch.save(
        gr.to_checkpoint(
            params, cfg, stats, pstats, ema_params=ema, extra_student_da3=cam, train_steps=1000
        ),
        path,
    )
    ck = gr.load_checkpoint(path)
    assert ck.config == cfg.replace(name="gam-reference", history=cfg.history)
    _assert_same(ck.params, params)
    assert ck.stats_key == "libero_spatial" and ck.stats_keys == tuple(stats)
    assert ck.train_steps == 1000
    for a, b in (
        (ck.action_stats, stats["libero_spatial"]),
        (ck.proprio_stats, pstats["libero_spatial"]),
    ):
        np.testing.assert_array_equal(a.q01, b.q01)
        np.testing.assert_array_equal(a.q99, b.q99)
        np.testing.assert_array_equal(a.mask, b.mask)
    assert sorted(ck.extra_student_da3) == sorted(cam)
    other = gr.load_checkpoint(path, stats_key="libero_goal")
    np.testing.assert_array_equal(other.action_stats.q01, stats["libero_goal"].q01)
    # EMA: trained DA3 blocks, predictor and head come from the *_ema entries.
    e = gr.load_checkpoint(path, use_ema=True)
    _assert_same(e.params["predictor"], ema["predictor"])
    _assert_same(e.params["action_head"], ema["action_head"])
    bb = e.params["da3"]["backbone"]
    last = f"blocks_{cfg.backbone.depth - 1}"
    _assert_same(bb[last], ema["da3"]["backbone"][last])
    _assert_same(bb["blocks_0"], params["da3"]["backbone"]["blocks_0"])  # frozen: no EMA


def test_config_is_honoured():
    cfg = gam.get_config("gam-small").replace(chunk=6, history=3, deep_causal_mask=False)
    cfg = cfg.replace(predictor=dataclasses.replace(cfg.predictor, language_mode="cross_attn"))
    back = gr.config_from_reference(gr.config_to_reference(cfg))
    assert back.predictor.language_mode == "cross_attn"
    assert back.chunk == 6 and back.history == 3 and back.deep_causal_mask is False
    assert back.split_layer == cfg.split_layer
    raw = gr.config_to_reference(cfg)
    raw["predictor"]["condition_mode"] = "concat"
    raw["predictor"]["deep_temporal_causal_mask"] = True
    back = gr.config_from_reference(raw)
    assert back.predictor.language_mode == "prefix" and back.deep_causal_mask is True
    for key, value, match in (
        ("language_encoder_type", "clip", "T5 only"),
        ("condition_mode", "film", "condition_mode"),
        ("input_proj_norm", "bn", "input_proj_norm"),
        ("num_register_tokens", 4, "register"),
    ):
        bad = gr.config_to_reference(cfg)
        bad["predictor"][key] = value
        with pytest.raises(ValueError, match=match):
            gr.config_from_reference(bad)
    bad = gr.config_to_reference(cfg)
    bad["action_head"]["pool_mode"] = "concat"
    with pytest.raises(ValueError, match="pool_mode"):
        gr.config_from_reference(bad)


def test_mismatched_checkpoints_fail_clearly(model):
    cfg, params, _ = model
    ckpt = gr.to_checkpoint(params, cfg, {"d": _stats(0)}, torch_tensors=False)
    bad = dict(ckpt, future_predictor=dict(ckpt["future_predictor"]))
    del bad["future_predictor"]["blocks.1.ffn.w_up.weight"]
    with pytest.raises(ValueError, match=r"future_predictor.*missing.*blocks\.1\.ffn\.w_up"):
        gr.load_checkpoint(bad)
    bad = dict(ckpt, action_head=dict(ckpt["action_head"]))
    bad["action_head"]["output.weight"] = np.zeros((9, 384), np.float32)
    with pytest.raises(ValueError, match=r"action_head.*mis-shaped.*output\.weight"):
        gr.load_checkpoint(bad)
    with pytest.raises(ValueError, match="missing 'action_normalizer'"):
        gr.load_checkpoint({k: v for k, v in ckpt.items() if k != "action_normalizer"})
    with pytest.raises(ValueError, match="no 'student_da3_ema'"):
        gr.load_checkpoint(ckpt, use_ema=True)
    with pytest.raises(KeyError, match="no stats for 'other'"):
        gr.load_checkpoint(ckpt, stats_key="other")


def test_init_from_a_track4world_file(tmp_path):
    """track4world_da3.pth: the DA3 state dict under ``backbone.`` beside other heads."""
    cfg = gam.get_config("gam-small")
    net = reference_state_dict("da3-small")
    ckpt = {"backbone." + k: torch.from_numpy(v) for k, v in net.items()}
    ckpt["tracker.head.weight"] = torch.zeros(3, 3)  # Track4World's own parts: dropped
    torch.save(ckpt, tmp_path / "track4world_da3.pth")
    params = gr.init_with_da3(cfg, jax.random.key(0), tmp_path / "track4world_da3.pth")
    assert set(params) == {"da3", "predictor", "action_head"}
    qkv = params["da3"]["backbone"]["blocks_5"]["attn"]["qkv"]["kernel"]
    np.testing.assert_array_equal(
        np.asarray(qkv), net["backbone.pretrained.blocks.5.attn.qkv.weight"].T
    )
    shapes = gam.GAM(cfg).param_shapes()
    assert jax.tree_util.tree_structure(params) == jax.tree_util.tree_structure(shapes)


# ------------------------------------------------ split vs trainable boundary (issue 10)
def _torch_shallow(net, images: np.ndarray) -> np.ndarray:
    """The reference shallow encoder: DA3 blocks 0 .. alt_start - 1 (all frame-local).

    What ``DA3GiantEncoder.encode_shallow_visual_slots`` computes (its target layer is
    ``alt_start - 1``, whatever ``freeze_blocks_before`` says). images (B, N, S, S, 3).
    """
    from tests.reference.da3_torch import to_torch_images

    trans = net.backbone.pretrained
    assert trans.rope_start >= trans.alt_start  # no RoPE before the split
    with torch.no_grad():
        x = trans.prepare_tokens_with_masks(to_torch_images(images))
        for blk in trans.blocks[: trans.alt_start]:
            x = trans.process_attention(x, blk, "local", pos=None)
    return x.numpy()


def _random_leaf(rng):
    """Random values of a sensible scale for a param (no init: eager init is slow)."""

    def leaf(path, shape):
        name = jax.tree_util.keystr(path)
        if name.endswith(("['scale']", "['gamma']")):
            return (1 + 0.2 * rng.standard_normal(shape.shape)).astype(np.float32)
        fan_in = shape.shape[0] if len(shape.shape) == 2 else 10
        return (rng.standard_normal(shape.shape) / np.sqrt(fan_in)).astype(np.float32)

    return leaf


@pytest.fixture(scope="module")
def freeze5():
    """A da3-small reference checkpoint trained with freeze_blocks_before=5 (alt_start 4)."""
    from tests.reference.da3_torch import build_reference_da3

    net = build_reference_da3("da3-small")
    cfg = gam.get_config("gam-small", image_size=28, history=2, chunk=4).replace(
        predictor=gam.PredictorConfig(
            width=32, depth=1, heads=2, ffn_hidden=64, language_len=6, language_dim=8
        )
    )
    heads = jax.tree_util.tree_map_with_path(
        _random_leaf(np.random.default_rng(5)), gam.GAM(cfg).head_param_shapes()
    )
    raw = gr.config_to_reference(cfg)
    raw["da3_finetune"]["freeze_blocks_before"] = 5
    ckpt = {  # as the reference writes it: its DA3 net under da3_model.model.
        "student_da3": {"da3_model.model." + k: v for k, v in net.state_dict().items()},
        "future_predictor": gr.predictor_state_dict(heads["predictor"], cfg),
        "action_head": gr.action_head_state_dict(heads["action_head"], cfg),
        "action_normalizer": gr.stats_to_reference({"d": _stats(0)}, "action"),
        "config": raw,
    }
    # Imported straight into a (1-device) sharding; the callable sees full GAM paths.
    rep = NamedSharding(Mesh(np.array(jax.devices()[:1]), ("fsdp",)), PartitionSpec())
    seen = []
    ck = gr.load_checkpoint(ckpt, shardings=lambda key: seen.append(key) or rep)
    assert sorted(seen) == sorted(params_io.flatten(gam.GAM(cfg).param_shapes()))
    assert all(x.sharding == rep for x in jax.tree_util.tree_leaves(ck.params))
    return net, ck


def test_split_comes_from_alt_start_not_the_freeze_setting(freeze5):
    from tests.reference.da3_torch import reference_deep, rel_err

    net, ck = freeze5
    cfg, params = ck.config, ck.params
    alt = net.backbone.pretrained.alt_start
    assert (alt, cfg.split_layer) == (4, 3) and cfg.freeze_blocks_before == 5
    labels = gam.lr_labels(params, cfg)["da3"]["backbone"]
    assert [labels[f"blocks_{i}"]["attn"]["qkv"]["kernel"] for i in range(7)] == (
        ["frozen"] * 5 + ["backbone"] * 2
    )
    assert gr.config_to_reference(cfg)["da3_finetune"]["freeze_blocks_before"] == 5

    # Actions: ours against the reference computation (torch DA3 up to alt_start - 1,
    # predictor, torch deep pass from alt_start, action head; predictor and head equal
    # the reference modules, tests/models/gam/test_reference_parity.py).
    b, h, v, c = 2, cfg.history, cfg.views, cfg.chunk
    rng = np.random.default_rng(7)
    images = rng.integers(0, 256, (b, h, v, 28, 28, 3), dtype=np.uint8)
    inputs = dict(
        proprio=rng.standard_normal((b, h, 7)).astype(np.float32),
        prev_actions=rng.standard_normal((b, h, c, 7)).astype(np.float32),
        language_emb=rng.standard_normal((b, 6, 8)).astype(np.float32),
        language_mask=np.arange(6)[None] < np.array([[3], [6]]),
    )

    model = gam.GAM(cfg)

    @jax.jit
    def ours(params):
        tok = model.encode(params, images)
        return tok, model.forward(params, tok, **inputs)

    tok, out = ours(params)
    ref_tok = _torch_shallow(net, images.reshape(b, h * v, 28, 28, 3))
    assert rel_err(tok, ref_tok.reshape(tok.shape)) <= 1e-5
    deep = reference_deep(
        net,
        np.asarray(out["next_tokens"]),
        np.asarray(out["action_tokens"]),
        causal=cfg.deep_causal_mask,
    )
    refined = deep["normed"][:, :, 1].reshape(b, h, v, -1)
    want = model.actions(params, refined, np.ones((b, h, v), bool))
    err = rel_err(out["actions_refine"], want)
    assert err <= 1e-4 and np.abs(want).max() > 0.1, err


def test_freeze_setting_is_validated():
    cfg = gam.get_config("gam-small")
    for bad in (3, 0, 13, 4.5):
        with pytest.raises(ValueError, match="freeze_blocks_before"):
            cfg.replace(freeze_blocks_before=bad)
    assert cfg.replace(freeze_blocks_before=12).trainable_from == 12  # every block frozen
    # Reference values outside (split, depth] mean the same as the nearest one we allow.
    raw = gr.config_to_reference(cfg)
    for ref_value, ours in ((0, None), (4, None), (7, 7), (40, 12)):
        raw["da3_finetune"]["freeze_blocks_before"] = ref_value
        assert gr.config_from_reference(raw).freeze_blocks_before == ours


# Keys the reference reads to construct its modules from a checkpoint's config (from
# train_robot.py / eval_libero_unified.py, create_stage1_backbone -> DA3GiantEncoder,
# ActionHeadV2, build_future_predictor -> GAMFuturePredictor, TextConditioner). Each
# has a reference default that differs from ours or no default at all.
REFERENCE_READS = {
    "stage_1": ("backbone_type", "model_name", "ckpt_path", "encoder_input_size"),
    "da3_finetune": ("n_views", "n_action_steps", "freeze_blocks_before", "use_temporal_embed"),
    "dataset": ("chunk_size", "n_views", "future_steps", "include_current_action", "image_size"),
    "action_head": (
        "type", "input_dim", "hidden_dim", "n_dims", "chunk_size", "num_blocks", "pool_mode",
        "chunk_position_encoding",
    ),
    "proprioception": ("proprio_dim",),
    "predictor": (
        "enabled", "type", "d_model", "depth", "num_heads", "ffn_ratio", "dropout",
        "num_patches_per_view", "num_register_tokens", "use_language", "language_dim",
        "language_len", "condition_mode", "input_proj_norm", "language_encoder_type",
        "t5_model", "H_choices", "deep_temporal_causal_mask",
    ),
}  # fmt: skip


def test_exported_config_is_enough_to_build_the_reference_modules(model):
    cfg = gam.get_config("gam-small").replace(chunk=6, history=3, freeze_blocks_before=6)
    raw = gr.config_to_reference(cfg, t5_model="google/flan-t5-large", da3_ckpt_path="/w/da3.pth")
    for section, keys in REFERENCE_READS.items():
        missing = [k for k in keys if raw.get(section, {}).get(k) is None]
        assert not missing, (section, missing)
    assert raw["predictor"]["t5_model"] == "google/flan-t5-large"
    assert raw["stage_1"]["ckpt_path"] == "/w/da3.pth"
    assert "normalization_stat_path" in raw["stage_1"]  # read; None = no latent stats
    # The consistency checks train_robot.py runs before building anything.
    ds, ft, head, pred = raw["dataset"], raw["da3_finetune"], raw["action_head"], raw["predictor"]
    frames = ds["future_steps"] + int(ds["include_current_action"])
    assert ft["n_action_steps"] == frames and max(pred["H_choices"]) <= frames - 1
    assert head["chunk_size"] == ds["chunk_size"] == 6 and ft["n_views"] == ds["n_views"]
    size = raw["stage_1"]["encoder_input_size"]
    assert ds["image_size"] == [size, size] and pred["num_patches_per_view"] == (size // 14) ** 2
    assert head["input_dim"] == cfg.backbone.width and ft["freeze_blocks_before"] == 6
    assert gr.config_from_reference(raw) == cfg.replace(name="gam-reference")
    # to_checkpoint writes the same, and the default T5 stays the paper's.
    small, params, _ = model
    ckpt = gr.to_checkpoint(
        params, small, {"d": _stats(0)}, torch_tensors=False, t5_model="/ckpt/t5-large"
    )
    assert ckpt["config"]["predictor"]["t5_model"] == "/ckpt/t5-large"
    assert gr.config_to_reference(cfg)["predictor"]["t5_model"] == "google-t5/t5-base"
    # A split the reference cannot express is refused rather than written wrong.
    other = cfg.replace(backbone=cfg.backbone.replace(split_layer=4), freeze_blocks_before=None)
    with pytest.raises(ValueError, match="alt_start - 1 = 3"):
        gr.config_to_reference(other)
