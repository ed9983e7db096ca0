"""The reference GAM training checkpoint (``.pt``) <-> gam_jax params, stats and config.

Layout written by the reference ``train_robot.py`` (``torch.save`` of a dict):

* ``student_da3``: ``DA3GiantEncoder.state_dict()``: the DA3 network under
  ``da3_model.model.`` (plus the same tensors again under the aliases ``backbone.`` and
  ``dpt_head.``), the unused Stage-1 extras ``action_token``, ``action_timestep_embed``,
  ``action_view_embed``, ``action_input_proj.*`` and the buffers ``encoder_mean/std``;
* ``future_predictor``: ``GAMFuturePredictor.state_dict()``; ``action_head``:
  ``ActionHeadV2.state_dict()``; ``proprio_head``, ``proprio_conditioner``: None here;
* ``text_conditioner_proj``: a Linear the predictor path never uses (it reads raw T5
  states);
* ``action_normalizer`` / ``proprio_normalizer``: ``{"format", "norm_mode", "eps",
  "default_key", "stats_by_key": {key: {"q01", "q99", "mask", ["mean", "std"]}}}``;
* ``config``: the OmegaConf training config as a dict; optimizer/scheduler/scaler state;
* optional EMA: ``ema`` (metadata) and ``student_da3_ema`` (blocks only),
  ``future_predictor_ema``, ``action_head_ema``, ``text_conditioner_proj_ema``.

Import honours ``predictor.condition_mode`` (``concat`` -> our ``prefix``,
``cross_attn``), ``predictor.deep_temporal_causal_mask``, the language encoder (T5 only:
CLIP checkpoints are refused) and the chunk settings; unsupported options (FiLM, a
BatchNorm input projection, ``pool_mode: concat``, an OFT head, register tokens) raise.
The DA3 part also accepts Track4World's ``track4world_da3.pth``: :func:`init_with_da3`
starts a GAM from it (through :func:`gam_jax.weights.da3.load_da3`).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from gam_jax.models.da3 import get_config as get_da3_config
from gam_jax.models.gam.config import (
    ActionHeadConfig,
    GAMConfig,
    LossConfig,
    PredictorConfig,
)
from gam_jax.normalization import NormStats
from gam_jax.weights import da3 as da3_weights
from gam_jax.weights import placement
from gam_jax.weights import t5 as t5_weights
from gam_jax.weights.io import _load_pickle, strip_prefixes, to_numpy

_log = logging.getLogger(__name__)

_LINEAR, _VEC = "linear", "vec"
_DA3_PREFIX = "da3_model.model."
DEFAULT_STATS_KEY = "__default__"
# Where the reference keeps the DA3 weights its encoder loads at construction.
DEFAULT_DA3_CKPT = "checkpoints/track4world_da3.pth"
EMA_KEYS = {
    "student_da3": "student_da3_ema",
    "future_predictor": "future_predictor_ema",
    "action_head": "action_head_ema",
}


@dataclasses.dataclass(frozen=True)
class ReferenceCheckpoint:
    """What :func:`load_checkpoint` returns.

    Attributes:
      config: the GAMConfig the checkpoint was trained with.
      params: ``{"da3", "predictor", "action_head"}``.
      action_stats, proprio_stats: normalisation of the selected dataset key
        (proprio: identity stats if the checkpoint has none).
      stats_key: that key; stats_keys: all keys in the checkpoint.
      train_steps: the checkpoint's step counter (or None).
      raw_config: the reference config dict.
      extra_student_da3: ``student_da3`` tensors of DA3 parts gam_jax does not model
        (camera encoder / decoder), kept so :func:`to_checkpoint` can write them back.
    """

    config: GAMConfig
    params: dict
    action_stats: NormStats
    proprio_stats: NormStats
    stats_key: str
    stats_keys: tuple[str, ...]
    train_steps: int | None
    raw_config: dict
    extra_student_da3: dict = dataclasses.field(default_factory=dict)


# ----------------------------------------------------------------- key tables
def _linear(tkey: str, path: tuple[str, ...], bias: bool = True) -> list:
    out = [(f"{tkey}.weight", path + ("kernel",), _LINEAR)]
    if bias:
        out.append((f"{tkey}.bias", path + ("bias",), _VEC))
    return out


def _norm(tkey: str, path: tuple[str, ...], bias: bool = False) -> list:
    out = [(f"{tkey}.weight", path + ("scale",), _VEC)]
    if bias:
        out.append((f"{tkey}.bias", path + ("bias",), _VEC))
    return out


def predictor_key_map(config: GAMConfig) -> list[tuple[str, tuple[str, ...], str]]:
    """(reference key, our path inside params["predictor"], kind) for every tensor."""
    c = config.predictor
    e: list = [("type_embed", ("type_embed",), _VEC)]
    if c.use_language:
        e += _linear("lang_proj", ("language", "proj"))
        e.append(("lang_pos", ("language", "pos"), _VEC))
        if c.language_mode == "prefix":
            e.append(("lang_type_embed", ("language", "type"), _VEC))
    e += _norm("in_proj.norm", ("in_proj", "norm"), bias=True)
    e += _linear("in_proj.mlp.0", ("in_proj", "fc1")) + _linear("in_proj.mlp.2", ("in_proj", "fc2"))
    for ref, ours in (
        ("proprio_token_proj", "proprio_proj"),
        ("action_history_proj", "action_proj"),
    ):
        e += _linear(f"{ref}.0", (ours, "fc1")) + _linear(f"{ref}.2", (ours, "fc2"))
    cross = c.use_language and c.language_mode == "cross_attn"
    for i in range(c.depth):
        b = f"blocks.{i}"
        p = (f"blocks_{i}",)
        if cross:
            names = {"attn_norm": "norm_self", "attn": "self_attn", "attn_scale": "ls_self",
                     "ffn_norm": "norm_ffn", "ffn_scale": "ls_ffn"}  # fmt: skip
        else:
            names = {"attn_norm": "norm1", "attn": "attn", "attn_scale": "ls1",
                     "ffn_norm": "norm2", "ffn_scale": "ls2"}  # fmt: skip
        e += _norm(f"{b}.{names['attn_norm']}", p + ("attn_norm",))
        a = f"{b}.{names['attn']}"
        e += _linear(f"{a}.qkv_proj", p + ("attn", "qkv"), bias=False)
        e += _linear(f"{a}.out_proj", p + ("attn", "out"), bias=False)
        e += _norm(f"{a}.q_norm", p + ("attn", "q_norm")) + _norm(
            f"{a}.k_norm", p + ("attn", "k_norm")
        )
        e.append((f"{b}.{names['attn_scale']}.gamma", p + ("attn_scale", "gamma"), _VEC))
        if cross:
            e += _norm(f"{b}.norm_cross", p + ("cross_norm",))
            for ref, ours in (("q_proj", "q"), ("kv_proj", "kv"), ("out_proj", "out")):
                e += _linear(f"{b}.cross_attn.{ref}", p + ("cross_attn", ours), bias=False)
            e += _norm(f"{b}.cross_attn.q_norm", p + ("cross_attn", "q_norm"))
            e += _norm(f"{b}.cross_attn.k_norm", p + ("cross_attn", "k_norm"))
            e.append((f"{b}.ls_cross.gamma", p + ("cross_scale", "gamma"), _VEC))
        e += _norm(f"{b}.{names['ffn_norm']}", p + ("ffn_norm",))
        for w in ("w_gate", "w_up", "w_down"):
            e += _linear(f"{b}.ffn.{w}", p + ("ffn", w), bias=False)
        e.append((f"{b}.{names['ffn_scale']}.gamma", p + ("ffn_scale", "gamma"), _VEC))
    for n in ("visual", "action", "proprio"):
        e += _norm(f"out_{n}_norm", (f"out_{n}_norm",))
    e += _linear("future_visual_proj", ("visual_out",))
    e += _linear("action_proj", ("action_out",))
    e += _linear("future_proprio_proj", ("proprio_out",))
    return e


def action_head_key_map(config: GAMConfig) -> list[tuple[str, tuple[str, ...], str]]:
    """(reference key, our path inside params["action_head"], kind) for every tensor."""
    e: list = []
    if config.action_head.chunk_position_encoding == "learned":
        e.append(("chunk_pos_embed", ("chunk_pos_embed",), _VEC))
    e += _linear("input_proj", ("input_proj",))
    for i in range(config.action_head.num_blocks):
        e += _norm(f"blocks.{i}.norm", (f"blocks_{i}", "norm"), bias=True)
        e += _linear(f"blocks.{i}.linear", (f"blocks_{i}", "linear"))
    e += _norm("norm_out", ("norm_out",), bias=True)
    e += _linear("output", ("output",))
    return e


# Tensors of the reference modules that the GAM path never reads (import skips them).
_IGNORED_PREDICTOR = ("sigreg",)


def _leaf(tree, path):
    for p in path:
        tree = tree[p]
    return tree


def _set(tree: dict, path, value) -> None:
    for p in path[:-1]:
        tree = tree.setdefault(p, {})
    tree[path[-1]] = value


def _convert(
    sd: Mapping[str, np.ndarray], table, shapes, where: str, ignored=(), shardings=None
) -> dict:
    sd = strip_prefixes(dict(sd))
    expected = {k for k, _, _ in table}
    missing = sorted(k for k in expected if k not in sd)
    unexpected = sorted(k for k in sd if k not in expected and not k.startswith(ignored))
    bad = []
    host: dict = {}
    for key, path, kind in table:
        if key not in sd:
            continue
        want = _leaf(shapes, path).shape
        a = np.asarray(sd[key], np.float32)
        a = a.T if kind == _LINEAR else a
        if a.shape != tuple(want):
            bad.append(f"{key}: {tuple(np.shape(sd[key]))} (as ours {a.shape}), want {tuple(want)}")
            continue
        host[path] = a
    problems = []
    if missing:
        problems.append(f"missing keys {missing[:10]}{' ...' if len(missing) > 10 else ''}")
    if unexpected:
        problems.append(
            f"unexpected keys {unexpected[:10]}{' ...' if len(unexpected) > 10 else ''}"
        )
    if bad:
        problems.append("mis-shaped: " + "; ".join(bad[:10]))
    if problems:
        raise ValueError(f"{where} does not match the config: " + " | ".join(problems))
    target = placement.lookup(shardings, ("/".join(p) for p in host), where)
    out: dict = {}
    for path, a in host.items():
        key = "/".join(path)
        _set(out, path, placement.put(a, None if target is None else target[key], key, where))
    return out


def predictor_params(
    sd: Mapping[str, Any], config: GAMConfig, where="future_predictor", shardings=None
) -> dict:
    """Reference ``future_predictor`` state dict -> ``params["predictor"]`` (strict).

    ``shardings``: each param's target sharding (:mod:`gam_jax.weights.placement`).
    """
    from gam_jax.models.gam import GAM

    shapes = GAM(config).head_param_shapes()["predictor"]
    sd = {k: to_numpy(v, k) for k, v in sd.items()}
    if any(k.startswith("in_proj.bn.") for k in sd):
        raise ValueError(
            f"{where}: BatchNorm input projection (input_proj_norm='bn') is unsupported"
        )
    return _convert(sd, predictor_key_map(config), shapes, where, _IGNORED_PREDICTOR, shardings)


def action_head_params(
    sd: Mapping[str, Any], config: GAMConfig, where="action_head", shardings=None
) -> dict:
    """Reference ``action_head`` state dict -> ``params["action_head"]`` (strict)."""
    from gam_jax.models.gam import GAM

    shapes = GAM(config).head_param_shapes()["action_head"]
    sd = {k: to_numpy(v, k) for k, v in sd.items()}
    return _convert(sd, action_head_key_map(config), shapes, where, shardings=shardings)


def da3_params(
    sd: Mapping[str, Any], config: GAMConfig, where="student_da3", shardings=None
) -> dict:
    """Reference ``student_da3`` state dict (or a bare DA3 one) -> ``params["da3"]``."""
    sd = strip_prefixes({k: to_numpy(v, k) for k, v in sd.items()})
    if any(k.startswith(_DA3_PREFIX) for k in sd):
        sd = {k[len(_DA3_PREFIX) :]: v for k, v in sd.items() if k.startswith(_DA3_PREFIX)}
    else:
        sd, _ = da3_weights.normalize_keys(sd)
    return da3_weights.params_from_state_dict(sd, config.backbone, where=where, shardings=shardings)


def _export(params: Mapping, table) -> dict[str, np.ndarray]:
    out = {}
    for key, path, kind in table:
        a = np.asarray(_leaf(params, path), np.float32)
        out[key] = np.ascontiguousarray(a.T if kind == _LINEAR else a)
    return out


def predictor_state_dict(params: Mapping, config: GAMConfig) -> dict[str, np.ndarray]:
    """``params["predictor"]`` -> the reference ``future_predictor`` state dict (numpy)."""
    return _export(params, predictor_key_map(config))


def action_head_state_dict(params: Mapping, config: GAMConfig) -> dict[str, np.ndarray]:
    """``params["action_head"]`` -> the reference ``action_head`` state dict (numpy)."""
    return _export(params, action_head_key_map(config))


# --------------------------------------------------------------------- config
def _get(d: Mapping, path: str, default=None):
    cur: Any = d
    for p in path.split("."):
        if not isinstance(cur, Mapping) or p not in cur:
            return default
        cur = cur[p]
    return cur


def _trainable_from(value: Any, backbone) -> int | None:
    """GAMConfig.freeze_blocks_before for the reference's ``freeze_blocks_before``.

    The reference freezes blocks ``< value`` (default alt_start). Blocks up to the split
    run under ``no_grad`` there, so any value <= alt_start trains the same blocks as
    alt_start (our None); a value past the last block freezes them all.
    """
    if value is None:
        return None
    value, first = int(value), backbone.default_split + 1
    if value < first:
        _log.info(
            "reference freeze_blocks_before=%d < alt_start=%d: blocks before the split get "
            "no gradient in the reference either; training blocks %d.. as it does",
            value, first, first,
        )  # fmt: skip
    return None if value <= first else min(value, backbone.depth)


def config_from_reference(cfg: Mapping[str, Any], **overrides) -> GAMConfig:
    """GAMConfig from the reference training config dict; unsupported options raise."""
    pred = _get(cfg, "predictor", {}) or {}
    if pred and not bool(pred.get("enabled", True)):
        raise ValueError("reference config: predictor.enabled is false (not a GAM checkpoint)")
    if str(pred.get("type", "gam")).lower() != "gam":
        raise ValueError(f"reference config: predictor.type {pred.get('type')!r} is unsupported")
    mode = str(pred.get("condition_mode", "cross_attn")).strip().lower()
    modes = {"concat": "prefix", "cross_attn": "cross_attn"}
    if mode not in modes:
        raise ValueError(
            f"reference config: predictor.condition_mode {mode!r} is unsupported "
            "(gam_jax has 'concat' -> prefix and 'cross_attn')"
        )
    use_language = bool(pred.get("use_language", True))
    if use_language:
        enc = str(pred.get("language_encoder_type", "clip")).strip().lower()
        if enc != "t5":
            raise ValueError(
                f"reference config: predictor.language_encoder_type {enc!r} is unsupported; "
                "gam_jax encodes language with T5 only (the paper's encoder)"
            )
    if str(pred.get("input_proj_norm", "ln")).lower() not in ("ln", "layernorm"):
        raise ValueError("reference config: predictor.input_proj_norm 'bn' is unsupported")
    n_reg = int(pred.get("num_register_tokens", 0))
    if n_reg:
        raise ValueError(f"reference config: predictor.num_register_tokens={n_reg}; DA3 has none")
    head = _get(cfg, "action_head", {}) or {}
    if str(head.get("type", "mlp_resnet")).lower() not in (
        "mlp_resnet", "mlp-resnet", "v2", "action_head_v2"
    ):  # fmt: skip
        raise ValueError(f"reference config: action_head.type {head.get('type')!r} is unsupported")
    if str(head.get("pool_mode", "mean")) != "mean":
        raise ValueError("reference config: action_head.pool_mode 'concat' is unsupported")
    da3_ft = _get(cfg, "da3_finetune", {}) or {}
    stage1 = _get(cfg, "stage_1", {}) or {}
    # The reference always splits at alt_start - 1 (DA3GiantEncoder.shallow_target_layer)
    # and resumes at alt_start; freeze_blocks_before only chooses the trained blocks.
    backbone = get_da3_config(str(stage1.get("model_name", "da3-giant")))
    freeze = _trainable_from(da3_ft.get("freeze_blocks_before"), backbone)
    width = int(pred.get("d_model", 1024))
    chunk = int(head.get("chunk_size", _get(cfg, "dataset.chunk_size", 8)))
    h_choices = pred.get("H_choices") or [1]
    reg = _get(cfg, "regularization", {}) or {}
    training = _get(cfg, "training", {}) or {}
    depth_type = str(reg.get("depth_loss_type", "da3_style")).lower()
    if depth_type == "da3_full" and (
        float(reg.get("lambda_ray", 0.0)) > 0 or float(reg.get("lambda_point", 0.0)) > 0
    ):
        _log.warning("reference ray/point depth terms are not implemented; using 'conf'")
    if float(pred.get("lambda_sigreg", 0.0)) > 0:
        _log.warning("reference SIGReg (lambda_sigreg > 0) is not implemented; ignored")
    feat_type = str(pred.get("feature_loss_type", "l2")).lower()
    feat_type = {"mse": "l2", "mae": "l1"}.get(feat_type, feat_type)
    hidden = head.get("hidden_dim")
    if hidden not in (None, "auto") and int(hidden) == backbone.width:
        hidden = None  # the default: the backbone width
    config = GAMConfig(
        name=str(_get(cfg, "name", "gam-reference") or "gam-reference"),
        backbone=backbone,
        image_size=int(stage1.get("encoder_input_size", 224)),
        views=int(da3_ft.get("n_views", _get(cfg, "dataset.n_views", 2))),
        history=int(max(h_choices)),
        chunk=chunk,
        action_dim=int(head.get("n_dims", 7)),
        proprio_dim=int(_get(cfg, "proprioception.proprio_dim", 7)),
        deep_causal_mask=bool(pred.get("deep_temporal_causal_mask", False)),
        freeze_blocks_before=freeze,
        predictor=PredictorConfig(
            width=width,
            depth=int(pred.get("depth", 12)),
            heads=int(pred.get("num_heads", 16)),
            ffn_hidden=int(width * float(pred.get("ffn_ratio", 4.0))),
            language_mode=modes[mode],
            use_language=use_language,
            language_len=int(pred.get("language_len", 77)),
            language_dim=int(pred.get("language_dim", 768)),
        ),
        action_head=ActionHeadConfig(
            hidden=None if hidden in (None, "auto") else int(hidden),
            num_blocks=int(head.get("num_blocks", 2)),
            chunk_position_encoding=str(head.get("chunk_position_encoding", "none")).lower(),
        ),
        loss=LossConfig(
            lambda_action=float(training.get("lambda_action", 3.0)),
            lambda_action_direct=float(training.get("lambda_action_direct", 1.0)),
            lambda_action_refine=float(training.get("lambda_action_refine", 1.0)),
            lambda_feat=float(pred.get("lambda_feat_future", 1.0)),
            feat_loss=feat_type,
            feat_target=str(pred.get("feature_target_mode", "future")).lower(),
            lambda_depth=float(reg.get("lambda_depth", 0.0)),
            depth_loss="conf" if depth_type == "da3_full" else "l1_grad",
            depth_grad_weight=float(reg.get("depth_grad_weight", 1.0)),
            depth_conf_weight=float(reg.get("lambda_depth_conf", 0.2)),
            lambda_proprio=float(pred.get("lambda_proprio_future", 0.0)),
            prev_action_drop=float(training.get("prev_action_mask_rate", 0.0)),
            prev_action_drop_first=bool(training.get("prev_action_mask_include_t0", False)),
        ),
    )
    return config.replace(**overrides) if overrides else config


def config_to_reference(
    config: GAMConfig,
    *,
    t5_model: str | Path = t5_weights.PAPER_HUB_ID,
    da3_ckpt_path: str | Path = DEFAULT_DA3_CKPT,
) -> dict[str, Any]:
    """The reference training config for ``config``: what its scripts read to build modules.

    Covers the keys :func:`config_from_reference` reads and those the reference
    ``train_robot.py`` / ``eval_libero_unified.py`` read to construct the DA3 encoder,
    the action head, the future predictor and the T5 text encoder (and the consistency
    checks they run between them: window length, chunk, views, image size).

    Args:
      t5_model: the T5 the policy was trained with (hub id or local directory), written
        as ``predictor.t5_model`` (the reference's ``T5EncoderModel.from_pretrained``).
      da3_ckpt_path: ``stage_1.ckpt_path``, the DA3 weights file the reference encoder
        loads while it is constructed (before ``student_da3`` overwrites them); its
        default is where the reference keeps Track4World's file. Teacher depth comes
        from it too, so name the DA3 that training started from.
    """
    b, p, h, lc = config.backbone, config.predictor, config.action_head, config.loss
    off = [k for k in ("proprio_input", "prev_action_input") if not getattr(config, k)]
    if off:
        raise ValueError(
            f"GAMConfig.{'/'.join(off)}=False has no reference equivalent (the reference "
            "always feeds both); its policy would read inputs this one never trained on. "
            "Export with --format torch (gam_jax.export.torch_runtime) instead."
        )
    if config.split_layer != b.alt_start - 1:
        raise ValueError(
            f"config_to_reference: split_layer={config.split_layer} cannot be written; the "
            f"reference always splits {b.name} at alt_start - 1 = {b.alt_start - 1}"
        )
    # A window of history + 1 frames: H context steps plus the next frame of the last.
    frames = config.history + 1
    return {
        "stage_1": {
            "backbone_type": "da3",
            "model_name": b.name,
            "ckpt_path": str(da3_ckpt_path),
            "encoder_input_size": config.image_size,
            "normalization_stat_path": None,
        },
        "da3_finetune": {
            "enabled": True,
            "freeze_blocks_before": config.trainable_from,
            "n_views": config.views,
            "n_action_steps": frames,
            "use_temporal_embed": False,
        },
        "action_head": {
            "type": "mlp_resnet",
            "input_dim": b.width,
            "hidden_dim": config.action_head_hidden,
            "n_dims": config.action_dim,
            "chunk_size": config.chunk,
            "chunk_position_encoding": h.chunk_position_encoding,
            "num_blocks": h.num_blocks,
            "pool_mode": "mean",
        },
        "proprioception": {"proprio_dim": config.proprio_dim},
        "predictor": {
            "enabled": True,
            "type": "gam",
            "d_model": p.width,
            "depth": p.depth,
            "num_heads": p.heads,
            "ffn_ratio": p.ffn_hidden / p.width,
            "dropout": 0.0,
            "num_patches_per_view": config.grid * config.grid,
            "input_proj_norm": "ln",
            "use_language": p.use_language,
            "language_dim": p.language_dim,
            "language_len": p.language_len,
            "language_encoder_type": "t5",
            "t5_model": str(t5_model),
            "condition_mode": "concat" if p.language_mode == "prefix" else "cross_attn",
            "num_register_tokens": 0,
            "deep_temporal_causal_mask": config.deep_causal_mask,
            "H_choices": list(range(1, config.history + 1)),
            "lambda_feat_future": lc.lambda_feat,
            "feature_loss_type": lc.feat_loss,
            "feature_target_mode": lc.feat_target,
            "lambda_proprio_future": lc.lambda_proprio,
        },
        "regularization": {
            "lambda_depth": lc.lambda_depth,
            "depth_grad_weight": lc.depth_grad_weight,
            "depth_loss_type": "da3_full" if lc.depth_loss == "conf" else "da3_style",
            "lambda_depth_conf": lc.depth_conf_weight,
        },
        "training": {
            "lambda_action": lc.lambda_action,
            "lambda_action_direct": lc.lambda_action_direct,
            "lambda_action_refine": lc.lambda_action_refine,
            "prev_action_mask_rate": lc.prev_action_drop,
            "prev_action_mask_include_t0": lc.prev_action_drop_first,
        },
        "dataset": {
            "chunk_size": config.chunk,
            "n_views": config.views,
            "future_steps": frames - 1,
            "include_current_action": True,
            "image_size": [config.image_size, config.image_size],
            "proprio_dim": config.proprio_dim,
        },
    }


# ---------------------------------------------------------------------- stats
def stats_from_reference(
    state: Mapping[str, Any] | None, key: str | None, dim: int, kind: str = "action"
):
    """(NormStats, chosen key, all keys) from a reference normaliser ``state_dict()``.

    ``kind`` ("action" | "proprio") sets the default mask of entries without one (the
    reference's: actions leave the last dim, the gripper, raw; proprio normalises all).
    ``state`` None gives identity stats (the reference runs without a proprio
    normaliser when none was configured).
    """
    if state is None:
        return NormStats.identity(dim), key or DEFAULT_STATS_KEY, ()
    mode = str(state.get("norm_mode", "q01_q99"))
    eps = float(state.get("eps", 1e-8))
    if "stats_by_key" in state:
        by_key = state["stats_by_key"]
    elif "q01" in state and "q99" in state:  # the single-dataset legacy format
        by_key = {DEFAULT_STATS_KEY: {"q01": state["q01"], "q99": state["q99"]}}
    else:
        raise ValueError(f"normaliser state has none of stats_by_key / q01+q99: {sorted(state)}")
    keys = tuple(by_key)
    chosen = key or state.get("default_key") or keys[0]
    if chosen not in by_key:
        raise KeyError(f"normaliser has no stats for {chosen!r}; keys: {list(keys)}")
    entry = by_key[chosen]
    arr = lambda v: None if v is None else to_numpy(v).astype(np.float32)
    mask = entry.get("mask")
    if mask is None:
        mask = np.ones(dim, bool)
        if kind == "action":
            mask[-1] = False
    stats = NormStats(
        q01=arr(entry["q01"]),
        q99=arr(entry["q99"]),
        mask=np.asarray(to_numpy(mask), bool),
        mode=mode,
        mean=arr(entry.get("mean")),
        std=arr(entry.get("std")),
        eps=eps,
    )
    if stats.dim != dim:
        raise ValueError(f"normaliser stats for {chosen!r} have {stats.dim} dims, expected {dim}")
    return stats, chosen, keys


def stats_to_reference(stats: Mapping[str, NormStats], kind: str) -> dict[str, Any]:
    """``{key: NormStats}`` -> a reference normaliser ``state_dict()`` (numpy arrays)."""
    first = next(iter(stats.values()))
    by_key = {}
    for k, s in stats.items():
        e = {"q01": s.q01.copy(), "q99": s.q99.copy(), "mask": s.mask.copy()}
        if s.mean is not None:
            e["mean"], e["std"] = s.mean.copy(), s.std.copy()
        by_key[k] = e
    return {
        "format": f"per_dataset_{kind}_norm_v2",
        "norm_mode": first.mode,
        "eps": first.eps,
        "default_key": next(iter(stats)),
        "stats_by_key": by_key,
    }


# ---------------------------------------------------------------- checkpoints
def _read(source: Any, allow_pickle: bool) -> Mapping[str, Any]:
    if isinstance(source, Mapping):
        return source
    path = Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"reference GAM checkpoint not found: {path}")
    return _load_pickle(path, allow_pickle)


def _with_ema(ckpt: Mapping[str, Any], part: str, where: str) -> Mapping[str, Any]:
    state = dict(ckpt[part])
    ema = ckpt.get(EMA_KEYS[part])
    if ema is None:
        raise ValueError(f"{where}: use_ema=True but the checkpoint has no {EMA_KEYS[part]!r}")
    ema = strip_prefixes({k: to_numpy(v, k) for k, v in ema.items()})
    unknown = sorted(set(ema) - set(strip_prefixes({k: 0 for k in state})))
    if unknown:
        raise ValueError(f"{where}: {EMA_KEYS[part]} has keys not in {part}: {unknown[:5]}")
    state = strip_prefixes({k: to_numpy(v, k) for k, v in state.items()})
    state.update(ema)
    return state


def load_checkpoint(
    source: Any,
    *,
    use_ema: bool = False,
    stats_key: str | None = None,
    allow_pickle: bool = False,
    shardings: placement.Shardings = None,
    **config_overrides,
) -> ReferenceCheckpoint:
    """Reads a reference training checkpoint (path or the loaded dict).

    Args:
      source: ``.pt`` path or the dict ``torch.load`` returns.
      use_ema: take the EMA tensors (``*_ema`` entries) where the checkpoint has them.
      stats_key: dataset key of the normalisers; None = their ``default_key``.
      allow_pickle: allow ``torch.load`` to run pickle code (trusted files only).
      shardings: where each param goes, for the whole ``{"da3", "predictor",
        "action_head"}`` tree (see :mod:`gam_jax.weights.placement`); None: the default
        device.
      config_overrides: GAMConfig fields replacing those derived from the checkpoint.
    """
    ckpt = _read(source, allow_pickle)
    where = "checkpoint" if isinstance(source, Mapping) else str(source)
    for k in ("student_da3", "future_predictor", "action_head", "action_normalizer", "config"):
        if ckpt.get(k) is None:
            raise ValueError(f"{where}: missing {k!r}; not a reference GAM training checkpoint")
    raw_cfg = dict(ckpt["config"])
    config = config_from_reference(raw_cfg, **config_overrides)
    parts = {}
    for part in ("student_da3", "future_predictor", "action_head"):
        parts[part] = _with_ema(ckpt, part, where) if use_ema else ckpt[part]
    sub = functools.partial(placement.subtree, shardings)
    params = {
        "da3": da3_params(parts["student_da3"], config, f"{where}: student_da3", sub("da3")),
        "predictor": predictor_params(
            parts["future_predictor"], config, f"{where}: future_predictor", sub("predictor")
        ),
        "action_head": action_head_params(
            parts["action_head"], config, f"{where}: action_head", sub("action_head")
        ),
    }
    act, key, keys = stats_from_reference(ckpt["action_normalizer"], stats_key, config.action_dim)
    prop, _, _ = stats_from_reference(
        ckpt.get("proprio_normalizer"), key, config.proprio_dim, "proprio"
    )
    steps = ckpt.get("train_steps")
    return ReferenceCheckpoint(
        config=config,
        params=params,
        action_stats=act,
        proprio_stats=prop,
        stats_key=key,
        stats_keys=keys,
        train_steps=None if steps is None else int(steps),
        raw_config=raw_cfg,
        extra_student_da3=_unmodelled(parts["student_da3"]),
    )


def _unmodelled(sd: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """``da3_model.model.*`` tensors of the DA3 groups gam_jax skips (cam_enc, ...)."""
    groups = tuple(_DA3_PREFIX + g for g in da3_weights.GROUPS.values())
    return {k: to_numpy(v, k) for k, v in strip_prefixes(dict(sd)).items() if k.startswith(groups)}


def init_with_da3(config: GAMConfig, rng, source: Any, *, allow_pickle: bool = False) -> dict:
    """Fresh GAM params whose DA3 part comes from a checkpoint (the start of training).

    ``source``: Track4World's ``track4world_da3.pth`` (the backbone GAM starts from; a
    ``backbone.`` wrapper), a DA3 hub file, a directory or hub id, anything
    :func:`gam_jax.weights.da3.load_da3` reads. Predictor and action head are random.
    """
    from gam_jax.models.gam import GAM

    da3, _ = da3_weights.load_da3(source, config=config.backbone, allow_pickle=allow_pickle)
    return {"da3": da3, **jax.jit(GAM(config)._init_heads)(rng)}


def _student_state_dict(params: Mapping, config: GAMConfig) -> dict[str, np.ndarray]:
    net = da3_weights.to_state_dict(params["da3"], config.backbone)
    d = config.backbone.width
    out = {_DA3_PREFIX + k: v for k, v in net.items()}
    # The encoder registers backbone and head a second time as attributes.
    out.update({k: v for k, v in net.items() if k.startswith("backbone.")})
    out.update(
        {"dpt_head." + k[len("head.") :]: v for k, v in net.items() if k.startswith("head.")}
    )
    # Stage-1 extras the GAM path never reads: written as the reference initialises them
    # (zeros here) so the file loads into the reference encoder without missing keys.
    out.update(
        {
            "action_token": np.zeros((1, 1, d), np.float32),
            "action_timestep_embed": np.zeros((1, 32, d), np.float32),
            "action_view_embed": np.zeros((1, 8, d), np.float32),
            "action_input_proj.weight": np.zeros((d, 7 * config.chunk), np.float32),
            "action_input_proj.bias": np.zeros((d,), np.float32),
            "encoder_mean": np.array([0.485, 0.456, 0.406], np.float32).reshape(1, 3, 1, 1),
            "encoder_std": np.array([0.229, 0.224, 0.225], np.float32).reshape(1, 3, 1, 1),
        }
    )
    return out


def to_checkpoint(
    params: Mapping,
    config: GAMConfig,
    action_stats: Mapping[str, NormStats],
    proprio_stats: Mapping[str, NormStats] | None = None,
    *,
    ema_params: Mapping | None = None,
    extra_student_da3: Mapping[str, np.ndarray] | None = None,
    train_steps: int = 0,
    torch_tensors: bool = True,
    t5_model: str | Path = t5_weights.PAPER_HUB_ID,
    da3_ckpt_path: str | Path = DEFAULT_DA3_CKPT,
) -> dict[str, Any]:
    """Our params + stats -> a dict in the reference training-checkpoint layout.

    ``torch.save(to_checkpoint(...), path)`` writes a file the reference scripts load.
    The unused ``text_conditioner_proj`` is written as an identity map (the reference
    eval refuses language checkpoints without it; the predictor never applies it).
    With ``ema_params`` the EMA entries are added (DA3: the trained blocks only).
    ``extra_student_da3`` (e.g. :attr:`ReferenceCheckpoint.extra_student_da3`) adds the
    DA3 camera encoder/decoder tensors gam_jax does not model, so the file also loads
    strictly into the reference encoder. ``t5_model`` and ``da3_ckpt_path`` go into the
    config (see :func:`config_to_reference`).
    """

    def tensors(sd):
        if not torch_tensors:
            return sd
        import torch

        return {k: torch.from_numpy(np.array(v)) for k, v in sd.items()}

    def normalizer(state):
        # The reference stores its statistics as torch tensors.
        by_key = {k: tensors(v) for k, v in state["stats_by_key"].items()}
        return {**state, "stats_by_key": by_key}

    e = config.predictor.language_dim
    student = _student_state_dict(params, config)
    for k, v in (extra_student_da3 or {}).items():
        if not k.startswith(tuple(_DA3_PREFIX + g for g in da3_weights.GROUPS.values())):
            raise ValueError(f"extra_student_da3 key {k!r} is not an unmodelled DA3 group")
        student[k] = np.asarray(v)
    ckpt: dict[str, Any] = {
        "student_da3": tensors(student),
        "future_predictor": tensors(predictor_state_dict(params["predictor"], config)),
        "action_head": tensors(action_head_state_dict(params["action_head"], config)),
        "proprio_head": None,
        "proprio_conditioner": None,
        "text_conditioner_proj": tensors(
            {"weight": np.eye(e, dtype=np.float32), "bias": np.zeros(e, np.float32)}
        ),
        "optimizer": None,
        "scheduler": None,
        "scaler": {},
        "action_normalizer": normalizer(stats_to_reference(action_stats, "action")),
        "proprio_normalizer": None
        if proprio_stats is None
        else normalizer(stats_to_reference(proprio_stats, "state")),
        "wandb_run_id": None,
        "train_steps": int(train_steps),
        "epoch": 0,
        "config": config_to_reference(config, t5_model=t5_model, da3_ckpt_path=da3_ckpt_path),
    }
    if ema_params is not None:
        # The reference EMA tracks the DA3 blocks that train (requires_grad).
        student = _student_state_dict(ema_params, config)
        prefix = _DA3_PREFIX + "backbone.pretrained.blocks."
        blocks = {
            k: v
            for k, v in student.items()
            if k.startswith(prefix) and int(k[len(prefix) :].split(".")[0]) >= config.trainable_from
        }
        ckpt.update(
            {
                "ema": {"enabled": True, "kind": "stage1_subset"},
                "student_da3_ema": tensors(blocks),
                "future_predictor_ema": tensors(
                    predictor_state_dict(ema_params["predictor"], config)
                ),
                "action_head_ema": tensors(
                    action_head_state_dict(ema_params["action_head"], config)
                ),
            }
        )
    return ckpt
