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

from gam_jax.models import gam
from gam_jax.normalization import NormStats
from gam_jax.weights import gam_reference as gr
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
