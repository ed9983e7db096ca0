"""DA3 configurations: the four any-view presets of the Depth Anything 3 package.

Values follow ``depth_anything_3/configs/da3-*.yaml`` and the DinoV2 factory functions
(``vit_small`` .. ``vit_giant2``): patch 14, no register tokens, learned position
embedding for a 518 x 518 image, alternating attention, QK-norm and 2-D RoPE from
``alt_start`` on, ``cat_token`` features at ``out_layers`` and a DualDPT head.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from gam_jax.models.da3.remat import RematPolicy, normalize_remat
from gam_jax.nn.attention import IMPLEMENTATIONS

DTypeName = Literal["float32", "bfloat16", "float16"]
_DTYPES = ("float32", "bfloat16", "float16")
RefViewStrategy = Literal["first", "middle", "saddle_balanced", "saddle_sim_range"]
REF_VIEW_STRATEGIES = ("first", "middle", "saddle_balanced", "saddle_sim_range")
# The package selects a reference view only from this many views on (constants.py).
REF_SELECTION_MIN_VIEWS = 3


@dataclasses.dataclass(frozen=True)
class DA3Config:
    """One DA3 network: ViT backbone plus DualDPT head.

    Attributes:
      name: preset name (``da3-small`` .. ``da3-giant``) or a free label.
      width: token width D.
      depth: number of transformer blocks.
      heads: attention heads (head_dim = width / heads, 64 in every preset).
      ffn: ``"mlp"`` (GELU MLP, hidden 4 D) or ``"swiglu"`` (fused w12, hidden 4096
        for giant: DinoV2's ``int(4 D * 2/3)`` rounded up to a multiple of 8).
      out_layers: the four blocks whose outputs feed the head.
      alt_start: first block of alternating attention; also where QK-norm, RoPE and the
        camera-token overwrite start (the package sets qknorm_start = rope_start =
        alt_start in every preset).
      split_layer: GAM's L_s, the last block of :func:`shallow`; None = alt_start - 1.
      patch_size: 14.
      pos_grid: side of the learned position-embedding grid (518 / 14 = 37).
      rope_freq: RoPE base frequency (100).
      head_features, head_out_channels: DualDPT widths (``features``, ``out_channels``).
      attn_impl: ``"xla"``, ``"cudnn"``, ``"chunked"`` or ``"auto"``, passed to
        gam_jax.nn.attention everywhere.
      param_dtype: dtype of backbone params made by :func:`init` and by the importer.
      dtype: compute dtype of the backbone (softmax and LayerNorm statistics stay fp32).
      head_dtype: params and compute dtype of the depth head (fp32 keeps depth exact).
      ref_view_strategy: reference-view choice of :func:`forward` for >= 3 views
        (the package default is ``"saddle_balanced"``); GAM's deep path always uses
        slot 0.
      remat: per-block ``jax.checkpoint`` policy for training, ``"none"``,
        ``"dots_saveable"`` (keep weight-matmul outputs, recompute attention) or
        ``"full"`` (keep block inputs only); see :mod:`.remat`. The old bool still
        loads (True -> "full", False -> "none").
      scan: run runs of identical blocks with ``lax.scan`` over stacked params
        (layout of :mod:`.scan`: ``backbone/scan_{first}_{last}``); compiles each
        repeated block once. Params come from :func:`.scan.stack_blocks`;
        checkpoints and importers keep the per-block ``backbone/blocks_{i}`` names.
    """

    name: str = "da3-small"
    width: int = 384
    depth: int = 12
    heads: int = 6
    ffn: Literal["mlp", "swiglu"] = "mlp"
    ffn_hidden: int = 1536
    out_layers: tuple[int, int, int, int] = (5, 7, 9, 11)
    alt_start: int = 4
    split_layer: int | None = None
    patch_size: int = 14
    pos_grid: int = 37
    rope_freq: float = 100.0
    head_features: int = 64
    head_out_channels: tuple[int, int, int, int] = (48, 96, 192, 384)
    attn_impl: Literal["xla", "cudnn", "chunked", "auto"] = "xla"
    param_dtype: DTypeName = "float32"
    dtype: DTypeName = "float32"
    head_dtype: DTypeName = "float32"
    ref_view_strategy: RefViewStrategy = "saddle_balanced"
    remat: RematPolicy = "none"
    scan: bool = False

    def __post_init__(self):
        object.__setattr__(self, "remat", normalize_remat(self.remat, "DA3Config.remat"))

        def bad(field: str, why: str):
            raise ValueError(f"DA3Config.{field}: {why} (got {getattr(self, field)!r})")

        for f in ("width", "depth", "heads", "ffn_hidden", "patch_size", "pos_grid"):
            if not isinstance(getattr(self, f), int) or getattr(self, f) <= 0:
                bad(f, "must be a positive int")
        if self.width % self.heads:
            bad("heads", f"must divide width {self.width}")
        if (self.width // self.heads) % 4:
            bad("heads", "head_dim must be a multiple of 4 for 2-D RoPE")
        if self.ffn not in ("mlp", "swiglu"):
            bad("ffn", "must be 'mlp' or 'swiglu'")
        if len(self.out_layers) != 4:
            bad("out_layers", "the DualDPT head needs exactly 4 layers")
        if list(self.out_layers) != sorted(set(self.out_layers)):
            bad("out_layers", "must be strictly increasing")
        if not 2 <= self.alt_start < self.depth:
            bad("alt_start", f"must be in [2, depth={self.depth})")
        for layer in self.out_layers:
            if not self.alt_start <= layer < self.depth:
                bad("out_layers", f"each must be in [alt_start={self.alt_start}, depth)")
            # An out layer is a global (odd) block: its 'local' half is the block before.
            # deep() relies on it to rebuild the local stream after any split layer.
            if layer % 2 != 1:
                bad("out_layers", "each must be an odd (global-attention) block")
        if self.split_layer is not None and not 0 <= self.split_layer < self.depth:
            bad("split_layer", f"must be in [0, depth={self.depth}) or None")
        if len(self.head_out_channels) != 4:
            bad("head_out_channels", "needs 4 entries")
        if self.head_features % 2 or (self.head_features // 2) % 4:
            bad("head_features", "half of it must be a multiple of 4 (UV embedding)")
        if self.attn_impl not in IMPLEMENTATIONS:
            bad("attn_impl", f"must be one of {IMPLEMENTATIONS}")
        for f in ("param_dtype", "dtype", "head_dtype"):
            if getattr(self, f) not in _DTYPES:
                bad(f, f"must be one of {_DTYPES}")
        if self.ref_view_strategy not in REF_VIEW_STRATEGIES:
            bad("ref_view_strategy", f"must be one of {REF_VIEW_STRATEGIES}")
        if not isinstance(self.scan, bool):
            bad("scan", "must be a bool")

    @property
    def head_dim(self) -> int:
        return self.width // self.heads

    @property
    def default_split(self) -> int:
        """The split layer used when none is given: ``split_layer`` or alt_start - 1."""
        return self.alt_start - 1 if self.split_layer is None else self.split_layer

    def is_global(self, block: int) -> bool:
        """True if ``block`` attends across all slots (odd blocks from alt_start on)."""
        return block >= self.alt_start and block % 2 == 1

    def replace(self, **changes) -> DA3Config:
        return dataclasses.replace(self, **changes)


_PRESETS: dict[str, dict] = {
    "da3-small": dict(
        width=384,
        depth=12,
        heads=6,
        ffn="mlp",
        ffn_hidden=1536,
        out_layers=(5, 7, 9, 11),
        alt_start=4,
        head_features=64,
        head_out_channels=(48, 96, 192, 384),
    ),
    "da3-base": dict(
        width=768,
        depth=12,
        heads=12,
        ffn="mlp",
        ffn_hidden=3072,
        out_layers=(5, 7, 9, 11),
        alt_start=4,
        head_features=128,
        head_out_channels=(96, 192, 384, 768),
    ),
    "da3-large": dict(
        width=1024,
        depth=24,
        heads=16,
        ffn="mlp",
        ffn_hidden=4096,
        out_layers=(11, 15, 19, 23),
        alt_start=8,
        head_features=256,
        head_out_channels=(256, 512, 1024, 1024),
    ),
    "da3-giant": dict(
        width=1536,
        depth=40,
        heads=24,
        ffn="swiglu",
        ffn_hidden=4096,
        out_layers=(19, 27, 33, 39),
        alt_start=13,
        head_features=256,
        head_out_channels=(256, 512, 1024, 1024),
    ),
}

CONFIG_NAMES: tuple[str, ...] = tuple(_PRESETS)


def get_config(name: str, **overrides) -> DA3Config:
    """The preset ``name`` (one of :data:`CONFIG_NAMES`), with field overrides.

    Example: ``get_config("da3-giant", dtype="bfloat16", attn_impl="cudnn")``.
    """
    if name not in _PRESETS:
        raise ValueError(f"unknown DA3 config {name!r}; choose one of {list(CONFIG_NAMES)}")
    return DA3Config(name=name, **{**_PRESETS[name], **overrides})
