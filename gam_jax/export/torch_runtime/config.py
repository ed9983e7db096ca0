"""The architecture the runtime builds, read from the exported ``config.json``.

``config.json`` holds the gam_jax ``GAMConfig`` as a plain dict (``"model"``). This module
reads the fields the rollout needs into small frozen dataclasses, so the runtime depends
on the file, not on gam_jax. Training-only fields (losses, remat, attention kernels,
dtypes) are ignored; a missing field is an error naming it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any


def _get(d: Mapping[str, Any], key: str, where: str):
    if key not in d:
        raise ValueError(f"{where}: missing field {key!r} (fields: {sorted(d)})")
    return d[key]


@dataclasses.dataclass(frozen=True)
class DA3Spec:
    """The DA3 backbone + DualDPT head (``GAMConfig.backbone``)."""

    width: int
    depth: int
    heads: int
    ffn: str  # "mlp" | "swiglu"
    ffn_hidden: int
    out_layers: tuple[int, ...]
    alt_start: int
    split_layer: int  # GAM's L_s, resolved (None in the config = alt_start - 1)
    patch_size: int
    pos_grid: int
    rope_freq: float
    head_features: int
    head_out_channels: tuple[int, ...]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "model.backbone") -> DA3Spec:
        g = lambda k: _get(d, k, where)
        split = d.get("split_layer")
        return cls(
            width=int(g("width")),
            depth=int(g("depth")),
            heads=int(g("heads")),
            ffn=str(g("ffn")),
            ffn_hidden=int(g("ffn_hidden")),
            out_layers=tuple(int(x) for x in g("out_layers")),
            alt_start=int(g("alt_start")),
            split_layer=int(g("alt_start")) - 1 if split is None else int(split),
            patch_size=int(g("patch_size")),
            pos_grid=int(g("pos_grid")),
            rope_freq=float(g("rope_freq")),
            head_features=int(g("head_features")),
            head_out_channels=tuple(int(x) for x in g("head_out_channels")),
        )

    def is_global(self, block: int) -> bool:
        """Odd blocks from alt_start on attend across all slots."""
        return block >= self.alt_start and block % 2 == 1


@dataclasses.dataclass(frozen=True)
class PredictorSpec:
    """The causal future predictor (``GAMConfig.predictor``)."""

    width: int
    depth: int
    heads: int
    ffn_hidden: int
    language_mode: str  # "prefix" | "cross_attn"
    use_language: bool
    language_len: int
    language_dim: int
    mask_language_padding: bool
    rope_theta: float
    rope_mults: tuple[float, float, float, float]
    norm_eps: float
    in_proj_eps: float

    @property
    def head_dim(self) -> int:
        return self.width // self.heads

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "model.predictor") -> PredictorSpec:
        g = lambda k: _get(d, k, where)
        if int(d.get("num_register_tokens", 0)):
            raise ValueError(f"{where}.num_register_tokens must be 0 (DA3 has no registers)")
        return cls(
            width=int(g("width")),
            depth=int(g("depth")),
            heads=int(g("heads")),
            ffn_hidden=int(g("ffn_hidden")),
            language_mode=str(g("language_mode")),
            use_language=bool(g("use_language")),
            language_len=int(g("language_len")),
            language_dim=int(g("language_dim")),
            mask_language_padding=bool(g("mask_language_padding")),
            rope_theta=float(g("rope_theta")),
            rope_mults=tuple(float(x) for x in g("rope_mults")),
            norm_eps=float(g("norm_eps")),
            in_proj_eps=float(g("in_proj_eps")),
        )


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """The whole GAM policy (``GAMConfig``)."""

    name: str
    backbone: DA3Spec
    predictor: PredictorSpec
    image_size: int
    views: int
    history: int
    chunk: int
    action_dim: int
    proprio_dim: int
    deep_causal_mask: bool
    head_hidden: int  # action head width (None in the config = backbone width)
    head_blocks: int
    head_chunk_embed: bool  # chunk_position_encoding == "learned"
    head_norm_eps: float
    proprio_input: bool = True  # False: the predictor's proprio input is zeros
    prev_action_input: bool = True  # False: its previous-chunk input is zeros

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "model") -> ModelSpec:
        g = lambda k: _get(d, k, where)
        backbone = DA3Spec.from_dict(g("backbone"), f"{where}.backbone")
        head = g("action_head")
        hw = lambda k: _get(head, k, f"{where}.action_head")
        hidden = head.get("hidden")
        spec = cls(
            name=str(d.get("name", "gam")),
            backbone=backbone,
            predictor=PredictorSpec.from_dict(g("predictor"), f"{where}.predictor"),
            image_size=int(g("image_size")),
            views=int(g("views")),
            history=int(g("history")),
            chunk=int(g("chunk")),
            action_dim=int(g("action_dim")),
            proprio_dim=int(g("proprio_dim")),
            deep_causal_mask=bool(g("deep_causal_mask")),
            head_hidden=backbone.width if hidden is None else int(hidden),
            head_blocks=int(hw("num_blocks")),
            head_chunk_embed=str(hw("chunk_position_encoding")) == "learned",
            head_norm_eps=float(hw("norm_eps")),
            # Absent from configs written before these existed: the inputs were on.
            proprio_input=bool(d.get("proprio_input", True)),
            prev_action_input=bool(d.get("prev_action_input", True)),
        )
        if spec.image_size % backbone.patch_size:
            raise ValueError(f"{where}.image_size {spec.image_size} is not a multiple of 14")
        if backbone.split_layer >= backbone.out_layers[0]:
            raise ValueError(f"{where}.backbone.split_layer must precede the first out layer")
        return spec

    @property
    def grid(self) -> int:
        return self.image_size // self.backbone.patch_size

    @property
    def tokens_per_view(self) -> int:
        return 1 + self.grid * self.grid

    @property
    def tokens_per_step(self) -> int:
        return self.views * self.tokens_per_view + 2
