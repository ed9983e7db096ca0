"""Hugging Face T5 checkpoints -> :mod:`gam_jax.models.t5` params, config and tokenizer.

Accepted sources: a local directory with ``config.json`` and ``model.safetensors``
(optionally sharded with ``model.safetensors.index.json``) or ``pytorch_model.bin``; or a
hub id (``google-t5/t5-base``), fetched with ``huggingface_hub.snapshot_download`` (needs
internet or a populated HF cache). Full seq2seq checkpoints (``T5ForConditionalGeneration``,
what t5-base ships) and encoder-only ones (``T5EncoderModel``) both work: decoder and
LM-head weights are ignored.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.models.t5.config import T5Config
from gam_jax.models.t5.tokenizer import ByteTokenizer, HFTokenizer, Tokenizer
from gam_jax.weights import io

_log = logging.getLogger(__name__)

PAPER_HUB_ID = "google-t5/t5-base"  # GAM's (and the reference's) instruction encoder
_TOKENIZER_FILES = ("tokenizer.json", "spiece.model", "tokenizer_config.json")


def resolve(source: str | Path) -> Path:
    """A local checkpoint directory for ``source`` (a directory or a hub id)."""
    path = Path(source).expanduser()
    if path.is_dir():
        return path
    if path.exists():
        raise ValueError(f"{path}: expected a checkpoint directory, got a file")
    try:
        from huggingface_hub import snapshot_download

        return Path(
            snapshot_download(
                str(source),
                allow_patterns=["*.json", "*.safetensors", "*.bin", "*.model", "*.txt"],
            )
        )
    except Exception as e:  # offline, unknown id, no permission
        raise FileNotFoundError(
            f"T5 checkpoint {str(source)!r} is neither a local directory nor fetchable "
            f"from the Hugging Face hub ({type(e).__name__}: {e})"
        ) from None


def load_config(path: str | Path, **overrides) -> T5Config:
    """Reads ``config.json`` of a checkpoint directory into a :class:`T5Config`."""
    path = resolve(path)
    cfg_file = path / "config.json"
    try:
        hf = json.loads(cfg_file.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{cfg_file}: missing (every HF checkpoint has one)") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{cfg_file}: not valid JSON ({e})") from None
    model_type = hf.get("model_type", "t5")
    if model_type not in ("t5", "mt5", "umt5"):
        raise ValueError(f"{cfg_file}: model_type {model_type!r} is not a T5 encoder")
    return T5Config.from_hf(hf, **overrides)


def read_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """All tensors of a checkpoint directory as float32 numpy arrays, keyed by HF name."""
    path = resolve(path)
    index = path / "model.safetensors.index.json"
    if index.exists():
        shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
        files = [path / s for s in shards]
    elif (path / "model.safetensors").exists():
        files = [path / "model.safetensors"]
    elif (path / "pytorch_model.bin").exists():
        files = [path / "pytorch_model.bin"]
    else:
        raise FileNotFoundError(
            f"{path}: no model.safetensors, model.safetensors.index.json or pytorch_model.bin"
        )
    out: dict[str, np.ndarray] = {}
    for f in files:
        out.update(io.read_state_dict(f)[0])
    return {k: np.asarray(v, np.float32) for k, v in out.items()}


def _take(state: Mapping[str, np.ndarray], key: str, shape: tuple[int, ...]) -> np.ndarray:
    if key not in state:
        raise KeyError(f"T5 checkpoint is missing {key!r}")
    arr = np.asarray(state[key], np.float32)
    if arr.shape != shape:
        raise ValueError(f"T5 checkpoint key {key!r} has shape {arr.shape}, expected {shape}")
    return arr


def convert_state_dict(state: Mapping[str, np.ndarray], config: T5Config) -> dict[str, Any]:
    """HF T5 state dict (torch layout) -> encoder params; errors name the key at fault."""
    c = config
    inner = c.num_heads * c.d_kv
    embed_key = (
        "encoder.embed_tokens.weight"
        if "encoder.embed_tokens.weight" in state
        else ("shared.weight")
    )
    params: dict[str, Any] = {
        "token_embed": {"embedding": _take(state, embed_key, (c.vocab_size, c.d_model))},
        "relative_attention_bias": {
            "embedding": _take(
                state,
                "encoder.block.0.layer.0.SelfAttention.relative_attention_bias.weight",
                (c.relative_attention_num_buckets, c.num_heads),
            )
        },
        "final_norm": {"scale": _take(state, "encoder.final_layer_norm.weight", (c.d_model,))},
    }
    for i in range(c.num_layers):
        pre = f"encoder.block.{i}.layer"
        att = {
            n: {"kernel": _take(state, f"{pre}.0.SelfAttention.{n}.weight", (inner, c.d_model)).T}
            for n in ("q", "k", "v")
        }
        att["o"] = {"kernel": _take(state, f"{pre}.0.SelfAttention.o.weight", (c.d_model, inner)).T}
        ffn_names = ("wi_0", "wi_1") if c.is_gated else ("wi",)
        ffn = {
            n: {"kernel": _take(state, f"{pre}.1.DenseReluDense.{n}.weight", (c.d_ff, c.d_model)).T}
            for n in ffn_names
        }
        ffn["wo"] = {
            "kernel": _take(state, f"{pre}.1.DenseReluDense.wo.weight", (c.d_model, c.d_ff)).T
        }
        params[f"blocks_{i}"] = {
            "attn_norm": {"scale": _take(state, f"{pre}.0.layer_norm.weight", (c.d_model,))},
            "attn": att,
            "ffn_norm": {"scale": _take(state, f"{pre}.1.layer_norm.weight", (c.d_model,))},
            "ffn": ffn,
        }
    extra = sorted(
        k
        for k in state
        if (m := re.match(r"encoder\.block\.(\d+)\.", k)) and int(m.group(1)) >= c.num_layers
    )
    if extra:
        raise ValueError(
            f"T5 checkpoint has encoder blocks beyond num_layers={c.num_layers}: {extra[:3]}..."
        )
    return params


def load(source: str | Path, **config_overrides) -> tuple[T5Config, dict[str, Any]]:
    """(config, params) of the T5 encoder in ``source`` (directory or hub id)."""
    path = resolve(source)
    config = load_config(path, **config_overrides)
    return config, convert_state_dict(read_state_dict(path), config)


def has_tokenizer_files(path: str | Path) -> bool:
    path = Path(path)
    return path.is_dir() and any((path / f).exists() for f in _TOKENIZER_FILES)


def load_tokenizer(
    source: str | Path | None, *, max_length: int = 77, fallback: str = "bytes"
) -> Tokenizer:
    """The HF tokenizer stored with a checkpoint, or the offline byte fallback.

    Args:
      source: checkpoint directory or hub id; None goes straight to the fallback.
      max_length: padded/truncated length (GAM: 77).
      fallback: ``"bytes"`` returns :class:`ByteTokenizer` (with a warning) when no
        tokenizer files can be found; ``"error"`` raises instead.
    """
    if fallback not in ("bytes", "error"):
        raise ValueError(f"fallback must be 'bytes' or 'error', got {fallback!r}")
    reason = "no source given"
    if source is not None:
        try:
            path = resolve(source)
        except FileNotFoundError as e:
            path, reason = None, str(e)
        if path is not None:
            if has_tokenizer_files(path):
                from transformers import AutoTokenizer

                return HFTokenizer(AutoTokenizer.from_pretrained(str(path)), max_length)
            reason = f"{path} holds none of {_TOKENIZER_FILES}"
    if fallback == "error":
        raise FileNotFoundError(f"no T5 tokenizer: {reason}")
    _log.warning(
        "T5 tokenizer: %s; using the offline ByT5-style byte tokenizer "
        "(meaningful only for byte-level checkpoints or models trained with it).",
        reason,
    )
    return ByteTokenizer(max_length)


def to_state_dict(params: Mapping[str, Any], config: T5Config) -> dict[str, np.ndarray]:
    """Encoder params -> an HF ``T5EncoderModel`` state dict (the inverse of
    :func:`convert_state_dict`)."""
    c = config
    a = lambda x: np.asarray(x, np.float32)  # noqa: E731
    sd = {
        "shared.weight": a(params["token_embed"]["embedding"]),
        "encoder.block.0.layer.0.SelfAttention.relative_attention_bias.weight": a(
            params["relative_attention_bias"]["embedding"]
        ),
        "encoder.final_layer_norm.weight": a(params["final_norm"]["scale"]),
    }
    sd["encoder.embed_tokens.weight"] = sd["shared.weight"]
    for i in range(c.num_layers):
        blk, pre = params[f"blocks_{i}"], f"encoder.block.{i}.layer"
        for n in ("q", "k", "v", "o"):
            sd[f"{pre}.0.SelfAttention.{n}.weight"] = a(blk["attn"][n]["kernel"]).T
        for n, p in blk["ffn"].items():
            sd[f"{pre}.1.DenseReluDense.{n}.weight"] = a(p["kernel"]).T
        sd[f"{pre}.0.layer_norm.weight"] = a(blk["attn_norm"]["scale"])
        sd[f"{pre}.1.layer_norm.weight"] = a(blk["ffn_norm"]["scale"])
    return sd


def save(params: Mapping[str, Any], config: T5Config, path: str | Path) -> Path:
    """Writes an HF-layout encoder checkpoint (``config.json`` + ``model.safetensors``)
    that :func:`load` (and ``transformers.T5EncoderModel``) reads back."""
    from gam_jax.weights import safetensors_io

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    hf = {
        "model_type": "t5",
        "architectures": ["T5EncoderModel"],
        "vocab_size": config.vocab_size,
        "d_model": config.d_model,
        "d_kv": config.d_kv,
        "d_ff": config.d_ff,
        "num_layers": config.num_layers,
        "num_heads": config.num_heads,
        "relative_attention_num_buckets": config.relative_attention_num_buckets,
        "relative_attention_max_distance": config.relative_attention_max_distance,
        "layer_norm_epsilon": config.layer_norm_epsilon,
        "feed_forward_proj": config.feed_forward_proj,
        "dropout_rate": 0.0,
        "is_encoder_decoder": False,
    }
    safetensors_io.save(to_state_dict(params, config), path / "model.safetensors")
    (path / "config.json").write_text(json.dumps(hf, indent=2) + "\n")
    return path
