"""A tiny GAM policy for tests: gam-small at 28 px with a 2-layer random HF T5."""

import dataclasses
from pathlib import Path

import jax
import numpy as np

from gam_jax.models import gam
from gam_jax.policy import NormStats

S, L, E, T5_VOCAB = 28, 8, 16, 300  # image size, language tokens, T5 width, T5 vocabulary
ACTION_STATS = NormStats(
    q01=np.array([-1.0, -2, -3, -0.5, -0.5, -0.5, 0]),
    q99=np.array([1.0, 2, 3, 0.5, 0.5, 0.5, 1]),
    mask=np.array([True] * 6 + [False]),
)
PROPRIO_STATS = NormStats(q01=-np.ones(7), q99=np.full(7, 3.0), mask=np.ones(7, bool))


def write_t5(path: Path) -> Path:
    """A random HF ``T5EncoderModel`` (d_model E, vocabulary >= the byte tokenizer's)."""
    import torch
    import transformers

    hf = transformers.T5Config(
        vocab_size=T5_VOCAB, d_model=E, d_kv=4, d_ff=24, num_layers=2, num_heads=4,
        relative_attention_num_buckets=8, dropout_rate=0.0, feed_forward_proj="relu",
    )  # fmt: skip
    torch.manual_seed(0)
    transformers.T5EncoderModel(hf).eval().save_pretrained(path)
    return path


def config_and_params(history: int = 2, chunk: int = 4):
    """gam-small at S px with language (L, E) and non-zero LayerScales (a live predictor)."""
    cfg = gam.get_config("gam-small", image_size=S, history=history, chunk=chunk)
    cfg = cfg.replace(predictor=dataclasses.replace(cfg.predictor, language_len=L, language_dim=E))
    params = gam.init(cfg, jax.random.key(0))
    params = jax.tree_util.tree_map_with_path(
        lambda p, x: x + 0.3 if "gamma" in jax.tree_util.keystr(p) else x, params
    )
    return cfg, params


def fake_t5(texts, length: int = L, width: int = E, valid: int = 4):
    """A deterministic stand-in for the T5 encoder: (n, length, width) states seeded by
    each text, and masks with the first ``valid`` tokens set."""
    emb = np.stack(
        [np.random.default_rng(sum(map(ord, t))).standard_normal((length, width)) for t in texts]
    ).astype(np.float32)
    mask = np.ones((len(texts), length), bool)
    mask[:, valid:] = False
    return emb, mask
