"""The ``gam-reference`` export: the reference GAM's training-checkpoint layout (``.pt``).

Directory::

    checkpoint.pt       torch.save of {student_da3, future_predictor, action_head,
                        action_normalizer, proprio_normalizer, text_conditioner_proj,
                        config, train_steps, ...} (gam_jax.weights.gam_reference.to_checkpoint)
    normalization.json, manifest.json

From a reference ``.pt`` source, what gam_jax does not model is carried over unchanged
(the DA3 camera encoder / decoder, the unused Stage-1 tensors, ``text_conditioner_proj``
and the raw training config), so every tensor of the source comes back identical. From
a policy directory the camera groups come from ``--da3-extras`` or are absent (the
reference loader is forgiving about them; the manifest lists them as missing).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gam_jax.export.manifest import cast

CHECKPOINT_FILE = "checkpoint.pt"
TENSOR_PARTS = (
    "student_da3",
    "future_predictor",
    "action_head",
    "text_conditioner_proj",
    "student_da3_ema",
    "future_predictor_ema",
    "action_head_ema",
)


def checkpoint_dict(ckpt, dtype: str) -> dict:
    """The reference checkpoint dict (torch tensors) of ``ckpt``."""
    import torch

    from gam_jax.weights import gam_reference

    key = ckpt.stats_key or gam_reference.DEFAULT_STATS_KEY
    proprio = None if ckpt.proprio_stats is None else {key: ckpt.proprio_stats}
    out = gam_reference.to_checkpoint(
        ckpt.params,
        ckpt.config,
        {key: ckpt.action_stats},
        proprio,
        extra_student_da3={"da3_model.model." + k: v for k, v in ckpt.da3_extras.items()},
        train_steps=ckpt.step or 0,
        torch_tensors=False,
    )
    if ckpt.reference is not None:  # a reference source: keep what gam_jax does not model
        out["student_da3"].update(ckpt.reference["student_da3"])
        if ckpt.reference["text_conditioner_proj"] is not None:
            out["text_conditioner_proj"] = dict(ckpt.reference["text_conditioner_proj"])
        out["config"] = ckpt.reference["config"]

    def tensors(sd):
        return {k: torch.from_numpy(np.array(cast(v, "float32"))).to(_torch_dtype(dtype))
                for k, v in sd.items()}  # fmt: skip

    for part in TENSOR_PARTS:
        if out.get(part) is not None:
            out[part] = tensors(out[part])
    for norm in ("action_normalizer", "proprio_normalizer"):
        state = out.get(norm)
        if state is not None:  # statistics stay float32, as the reference stores them
            by_key = {
                k: {n: torch.from_numpy(np.array(a)) for n, a in e.items()}
                for k, e in state["stats_by_key"].items()
            }
            out[norm] = {**state, "stats_by_key": by_key}
    return out


def _torch_dtype(dtype: str):
    import torch

    return torch.bfloat16 if dtype == "bfloat16" else torch.float32


def write(ckpt, directory: Path, dtype: str) -> dict:
    import torch

    from gam_jax.export.da3_hub import missing_groups

    out = checkpoint_dict(ckpt, dtype)
    torch.save(out, directory / CHECKPOINT_FILE)
    parts = [out[p] for p in ("student_da3", "future_predictor", "action_head")]
    return {
        "tensor_count": sum(len(p) for p in parts),
        "param_count": int(sum(t.numel() for p in parts for t in p.values())),
        "missing_groups": missing_groups(ckpt.config.backbone.name, ckpt.da3_extras),
    }


def read(directory: Path, config=None):
    """``gam_reference.load_checkpoint`` of the export's ``checkpoint.pt``; with ``config``
    (the manifest's GAMConfig) its fields replace those derived from the file's config."""
    import dataclasses

    from gam_jax.weights import gam_reference

    overrides = {}
    if config is not None:
        overrides = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    return gam_reference.load_checkpoint(directory / CHECKPOINT_FILE, **overrides)
