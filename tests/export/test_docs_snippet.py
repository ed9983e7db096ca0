"""docs/export.md's language snippet, run as written on the torch export of a byte-tokenizer
run (``t5: random``, the trainer's default): the ids and T5 states it computes are the ones
the policy was trained with (gam_jax's ByteTokenizer and TextEncoder)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

DOC = Path(__file__).resolve().parents[2] / "docs" / "export.md"


def _snippet() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    (block,) = [b for b in blocks if "AutoTokenizer.from_pretrained(t5)" in b]
    return block


def test_language_snippet_on_a_byte_tokenizer_export(tiny, tmp_path, monkeypatch):
    from gam_jax.export import export
    from gam_jax.policy import save_policy
    from gam_jax.train import language
    from tests.policy.tiny import ACTION_STATS

    cfg, params, _, _, _ = tiny
    lang = language.build(language.RANDOM, cfg, tmp_path / "run")  # writes run/t5
    assert lang.tokenizer == "bytes"
    policy = save_policy(
        tmp_path / "run" / "policy_1", cfg, params, ACTION_STATS,
        t5=lang.source, tokenizer="bytes", bundle_t5=True,
    )  # fmt: skip
    export(policy, "torch", tmp_path / "exports" / "gam_torch")

    monkeypatch.chdir(tmp_path)  # the snippet names exports/gam_torch
    scope: dict = {}
    exec(compile(_snippet(), str(DOC), "exec"), scope)

    texts = ["put the bowl on the plate"] * 8
    ids, mask = lang.encoder.tokenizer(texts)
    np.testing.assert_array_equal(scope["batch"]["input_ids"].numpy(), ids)
    np.testing.assert_array_equal(scope["mask"].numpy(), mask)
    odd = ["ünïcode ✓ </s> <pad> x " * 3, ""]  # special-token text stays bytes
    L = cfg.predictor.language_len
    b = scope["tok"](odd, padding="max_length", truncation=True, max_length=L, return_tensors="np")
    np.testing.assert_array_equal(b["input_ids"], lang.encoder.tokenizer(odd)[0])
    emb, _ = lang(texts)
    got = scope["emb"].numpy()
    assert got.shape == emb.shape == (8, cfg.predictor.language_len, cfg.predictor.language_dim)
    np.testing.assert_allclose(got, emb, atol=1e-4, rtol=1e-4)
