"""Frozen T5 embeddings of the instructions, computed once per distinct instruction.

The data pipeline hands instructions over as UTF-8 bytes; :class:`Language` turns a batch
of them into ``language_emb`` (B, L, E) float32 and ``language_mask`` (B, L) bool. The
encoder runs jitted on the accelerator and every distinct instruction is encoded once
(the mixture has a few thousand), then served from the host-side cache.

``t5="random"`` builds a small randomly initialised T5 with the byte tokenizer and writes
it into the run directory (HF layout), so an offline run (the demo) has an instruction
encoder that policy directories can bundle; its embeddings still tell instructions apart.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from gam_jax.models.gam import GAMConfig
from gam_jax.models.t5 import ByteTokenizer, TextEncoder
from gam_jax.models.t5 import encoder as t5_encoder
from gam_jax.models.t5.config import T5Config
from gam_jax.weights import t5 as t5_weights

RANDOM = "random"
BYTE_VOCAB = 259  # ByteTokenizer: 256 bytes + pad / eos / unk


@dataclasses.dataclass
class Language:
    """The run's instruction encoder and where it lives (for policy directories).

    Attributes:
      encoder: the cached text encoder.
      source: T5 directory or hub id a policy directory should name.
      tokenizer: ``"hf"`` or ``"bytes"`` (see :mod:`gam_jax.policy.checkpoint`).
    """

    encoder: TextEncoder
    source: str
    tokenizer: str

    def __call__(self, texts) -> tuple[np.ndarray, np.ndarray]:
        """Instructions (B,) (bytes or str) -> (emb (B, L, E) float32, mask (B, L) bool)."""
        return self.encoder(list(texts))


def random_t5_config(model: GAMConfig) -> T5Config:
    """A small T5 matching the predictor's language width and length."""
    d = model.predictor.language_dim
    heads = max(1, d // 16)
    return T5Config(
        vocab_size=BYTE_VOCAB,
        d_model=d,
        d_kv=d // heads,
        d_ff=2 * d,
        num_layers=2,
        num_heads=heads,
        relative_attention_num_buckets=8,
        relative_attention_max_distance=32,
        max_length=model.predictor.language_len,
    )


def build(source: str, model: GAMConfig, workdir: str | Path, seed: int = 0) -> Language:
    """The instruction encoder for a run; errors name the fields that disagree."""
    lp = model.predictor
    tokenizer_kind = None
    if source == RANDOM:
        path = Path(workdir).expanduser().resolve() / "t5"
        if not (path / "config.json").exists():
            cfg = random_t5_config(model)
            params = t5_encoder.init(cfg, jax.random.key(seed))
            t5_weights.save(jax.device_get(params), cfg, path)
        source, tokenizer_kind = str(path), "bytes"
    cfg, params = t5_weights.load(source, max_length=lp.language_len)
    if cfg.d_model != lp.language_dim:
        raise ValueError(
            f"T5 {source!r} has d_model={cfg.d_model} but model.predictor.language_dim="
            f"{lp.language_dim}; set --model.predictor.language-dim {cfg.d_model}"
        )
    if tokenizer_kind is None:
        has_files = t5_weights.has_tokenizer_files(t5_weights.resolve(source))
        tokenizer_kind = "hf" if has_files else "bytes"
    if tokenizer_kind == "hf":
        tok = t5_weights.load_tokenizer(source, max_length=lp.language_len, fallback="error")
    else:
        tok = ByteTokenizer(lp.language_len, vocab_size=cfg.vocab_size)
    return Language(TextEncoder(params, cfg, tok), str(source), tokenizer_kind)
