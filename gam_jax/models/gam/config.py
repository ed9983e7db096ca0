"""GAM configuration: backbone, causal future predictor, action head and losses.

Presets (:func:`get_config`):

* ``gam-giant``: the paper model. DA3-giant backbone split after block 12 (L_s), a
  1024-wide 12-layer predictor with language as a 77-token prefix, H = 4, C = 8, two
  views, the global blocks after the split step-causal (the paper's Sec. 3.3).
* ``gam-small``: DA3-small backbone (split after block 3), a 128-wide 2-layer predictor,
  for CPU tests and demos.

Every field overrides from the command line with tyro (``--model.predictor.depth 6``).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from gam_jax.models.da3.config import DA3Config
from gam_jax.models.da3.config import get_config as get_da3_config
from gam_jax.models.da3.remat import RematPolicy, normalize_remat
from gam_jax.nn.attention import IMPLEMENTATIONS

LanguageMode = Literal["prefix", "cross_attn"]
LANGUAGE_MODES = ("prefix", "cross_attn")
DTYPES = ("float32", "bfloat16")


def _positive(obj, *fields):
    for f in fields:
        v = getattr(obj, f)
        if not isinstance(v, int) or v <= 0:
            raise ValueError(f"{type(obj).__name__}.{f} must be a positive int, got {v!r}")


def _nonneg(obj, *fields):
    for f in fields:
        v = getattr(obj, f)
        if not isinstance(v, int | float) or v < 0:
            raise ValueError(f"{type(obj).__name__}.{f} must be >= 0, got {v!r}")


def _choice(obj, field, choices):
    v = getattr(obj, field)
    if v not in choices:
        raise ValueError(f"{type(obj).__name__}.{field} must be one of {choices}, got {v!r}")


@dataclasses.dataclass(frozen=True)
class PredictorConfig:
    """The causal future predictor (reference: ``GAMFuturePredictor``).

    Attributes:
      width: predictor width d_g.
      depth: transformer blocks.
      heads: attention heads (head_dim = width / heads, >= 8 for the 4-D RoPE split).
      ffn_hidden: SwiGLU hidden width (reference: width * ffn_ratio).
      language_mode: ``"prefix"`` (paper; reference ``condition_mode="concat"``): language
        tokens lead the sequence, see only language, every step sees all of them;
        ``"cross_attn"`` (reference code default): language is K/V of a cross-attention
        sub-layer in every block.
      use_language: False drops the language path (an ablation in the reference).
      language_len: language tokens (T5 tokenizer max_length, 77).
      language_dim: language embedding width (768 for t5-base).
      mask_language_padding: in prefix mode the reference zeroes padded language tokens
        but still lets every query attend to them; True also removes them as keys.
        Cross-attention always masks padding (as the reference).
      num_register_tokens: backbone register tokens per view (DA3: 0). Type embeddings
        keep the reference's 5 rows (cls, register, patch, proprio, prev-action).
      rope_theta: base RoPE frequency; per-axis multipliers below.
      rope_mults: multipliers for the (t, v, y, x) axes. With the reference's dim split
        the t axis gets the first (smallest) frequency group; see :mod:`.rope`.
      norm_eps: RMS-norm epsilon (blocks, q/k norms, output norms).
      in_proj_eps: LayerNorm epsilon of the input projection.
      attn_impl: ``"xla"``, ``"cudnn"``, ``"chunked"`` or ``"auto"`` (gam_jax.nn.attention).
      dtype: compute dtype (norm statistics and softmax stay float32).
      remat: ``jax.checkpoint`` policy of each block in training: ``"none"``,
        ``"dots_saveable"`` or ``"full"`` (see gam_jax.models.da3.remat).
    """

    width: int = 1024
    depth: int = 12
    heads: int = 16
    ffn_hidden: int = 4096
    language_mode: LanguageMode = "prefix"
    use_language: bool = True
    language_len: int = 77
    language_dim: int = 768
    mask_language_padding: bool = False
    num_register_tokens: int = 0
    rope_theta: float = 10000.0
    rope_mults: tuple[float, float, float, float] = (10.0, 5.0, 1.0, 1.0)
    norm_eps: float = 1e-6
    in_proj_eps: float = 1e-6
    attn_impl: Literal["xla", "cudnn", "chunked", "auto"] = "xla"
    dtype: str = "float32"
    remat: RematPolicy = "none"

    def __post_init__(self):
        object.__setattr__(self, "remat", normalize_remat(self.remat, "PredictorConfig.remat"))
        _positive(self, "width", "depth", "heads", "ffn_hidden", "language_len", "language_dim")
        if self.width % self.heads:
            raise ValueError(f"PredictorConfig.heads={self.heads} must divide width={self.width}")
        if self.head_dim < 8 or self.head_dim % 2:
            raise ValueError(
                f"PredictorConfig.heads: head_dim {self.head_dim} must be even and >= 8 "
                "for the 4-D RoPE split"
            )
        _choice(self, "language_mode", LANGUAGE_MODES)
        _choice(self, "attn_impl", IMPLEMENTATIONS)
        _choice(self, "dtype", DTYPES)
        if not isinstance(self.num_register_tokens, int) or self.num_register_tokens < 0:
            raise ValueError(
                "PredictorConfig.num_register_tokens must be an int >= 0, got "
                f"{self.num_register_tokens!r}"
            )
        if len(self.rope_mults) != 4 or min(self.rope_mults) <= 0:
            raise ValueError(
                f"PredictorConfig.rope_mults needs 4 positive values, got {self.rope_mults!r}"
            )
        if self.rope_theta <= 1:
            raise ValueError(f"PredictorConfig.rope_theta must be > 1, got {self.rope_theta!r}")
        if self.norm_eps <= 0 or self.in_proj_eps <= 0:
            raise ValueError("PredictorConfig.norm_eps and in_proj_eps must be > 0")

    @property
    def head_dim(self) -> int:
        return self.width // self.heads


@dataclasses.dataclass(frozen=True)
class ActionHeadConfig:
    """The action head (reference: ``ActionHeadV2``, pool_mode "mean").

    Attributes:
      hidden: MLP width; None = the backbone width D.
      num_blocks: residual blocks ``x + ReLU(Linear(LN(x)))``.
      chunk_position_encoding: ``"learned"`` (per-chunk-step embedding, paper) or
        ``"none"`` (one Linear(hidden, C * action_dim) output).
      norm_eps: LayerNorm epsilon (torch default 1e-5).
    """

    hidden: int | None = None
    num_blocks: int = 2
    chunk_position_encoding: Literal["learned", "none"] = "learned"
    norm_eps: float = 1e-5

    def __post_init__(self):
        if self.hidden is not None:
            _positive(self, "hidden")
        if not isinstance(self.num_blocks, int) or self.num_blocks < 0:
            raise ValueError(f"ActionHeadConfig.num_blocks must be >= 0, got {self.num_blocks!r}")
        _choice(self, "chunk_position_encoding", ("learned", "none"))
        if self.norm_eps <= 0:
            raise ValueError(f"ActionHeadConfig.norm_eps must be > 0, got {self.norm_eps!r}")


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """L_total = lambda_action * (direct + refine) + lambda_feat * L_feat + lambda_depth * L_depth
    (+ lambda_proprio * L_proprio).

    Attributes:
      lambda_action, lambda_feat, lambda_depth: the paper's 3 / 1 / 3.
      lambda_action_direct, lambda_action_refine: weights of the two action paths inside
        L_act (1 / 1).
      feat_loss: ``"l1"`` (paper) or ``"l2"`` (the reference code's default).
      feat_target: ``"future"`` (predict the next tokens) or ``"delta"`` (predict the
        change from the current tokens; a reference option).
      depth_loss: ``"l1_grad"`` (paper/reference: masked L1 + finite-difference gradient
        L1, prediction not aligned), ``"ssi"`` (MiDaS: per-frame scale-and-shift alignment
        then L1 and multi-scale gradients) or ``"conf"`` (DA3/VGGT confidence-weighted L1
        with a log-confidence penalty).
      depth_grad_weight: weight of the gradient term.
      depth_conf_weight: log-penalty weight of ``"conf"`` (reference lambda_depth_conf).
      ssi_scales: gradient scales of ``"ssi"``.
      depth_scale: ground-truth depth is divided by a per-sample scene scale:
        ``"pointmap"`` (mean distance of valid back-projected points in the reference
        camera frame, needs intrinsics and extrinsics), ``"median"`` (median valid depth)
        or ``"none"``.
      depth_scale_without_geometry: what ``"pointmap"`` does for a batch that has depth but
        no intrinsics/extrinsics: ``"median"`` or ``"error"``.
      depth_scale_min: lower bound of the scene scale (1e-3).
      lambda_proprio: L1 on the predictor's next-proprio head (reference
        lambda_proprio_future, 0 in the paper).
      prev_action_drop: probability of zeroing a step's previous-chunk input during
        training (reference prev_action_mask_rate, scheduled-sampling style; 0 = off).
      prev_action_drop_first: also drop it at step 0 (reference
        prev_action_mask_include_t0).
    """

    lambda_action: float = 3.0
    lambda_action_direct: float = 1.0
    lambda_action_refine: float = 1.0
    lambda_feat: float = 1.0
    feat_loss: Literal["l1", "l2"] = "l1"
    feat_target: Literal["future", "delta"] = "future"
    lambda_depth: float = 3.0
    depth_loss: Literal["l1_grad", "ssi", "conf"] = "l1_grad"
    depth_grad_weight: float = 1.0
    depth_conf_weight: float = 0.2
    ssi_scales: int = 4
    depth_scale: Literal["pointmap", "median", "none"] = "pointmap"
    depth_scale_without_geometry: Literal["median", "error"] = "median"
    depth_scale_min: float = 1e-3
    lambda_proprio: float = 0.0
    prev_action_drop: float = 0.0
    prev_action_drop_first: bool = False

    def __post_init__(self):
        _nonneg(
            self,
            "lambda_action",
            "lambda_action_direct",
            "lambda_action_refine",
            "lambda_feat",
            "lambda_depth",
            "depth_grad_weight",
            "depth_conf_weight",
            "lambda_proprio",
            "prev_action_drop",
        )
        if self.prev_action_drop > 1:
            raise ValueError(
                f"LossConfig.prev_action_drop must be <= 1, got {self.prev_action_drop!r}"
            )
        _choice(self, "feat_loss", ("l1", "l2"))
        _choice(self, "feat_target", ("future", "delta"))
        _choice(self, "depth_loss", ("l1_grad", "ssi", "conf"))
        _choice(self, "depth_scale", ("pointmap", "median", "none"))
        _choice(self, "depth_scale_without_geometry", ("median", "error"))
        _positive(self, "ssi_scales")
        if self.depth_scale_min <= 0:
            raise ValueError(
                f"LossConfig.depth_scale_min must be > 0, got {self.depth_scale_min!r}"
            )


@dataclasses.dataclass(frozen=True)
class GAMConfig:
    """The whole policy.

    Attributes:
      name: preset name or a free label.
      backbone: the DA3 network (its ``split_layer`` is GAM's L_s; None = alt_start - 1).
      image_size: square input side S (224).
      views: V (view 0 external, view 1 wrist).
      history: H, context steps (4 in pretraining, 1 in post-training); the model runs
        on any H, this is the default of the policy and of shape checks.
      chunk: C, actions per chunk (8).
      action_dim, proprio_dim: 7 and 7.
      deep_causal_mask: the global blocks after the split let a query at step t see only
        slots of steps <= t (reference ``deep_temporal_causal_mask``).
      train_backbone_extras: also train the backbone's camera token and final norm (the
        reference freezes everything of the backbone but the blocks after the split).
      freeze_blocks_before: DA3 blocks with a lower index are frozen, the rest train
        (reference ``da3_finetune.freeze_blocks_before``); None = ``split_layer + 1``,
        every block after the split trains. It moves only the trainable boundary, never
        the split. In ``(split_layer, backbone.depth]``: blocks up to the split run under
        ``stop_gradient`` (as in the reference), so they cannot train; ``depth`` freezes
        every block.
      proprio_input, prev_action_input: feed the predictor the step's proprio / previous
        chunk (True, the paper). False zeroes that input in training and at inference
        alike (its token stays, so the geometry and the weights are unchanged): with a
        slow expert the history alone predicts most of a chunk (``bench.action_baselines``'
        ``history_mlp``), so a policy can fit its demonstrations without locating the
        object, then fail from an episode's first chunk (behaviour cloning's copycat
        problem).
      predictor, action_head, loss: sub-configs.
    """

    name: str = "gam-giant"
    backbone: DA3Config = dataclasses.field(default_factory=lambda: get_da3_config("da3-giant"))
    image_size: int = 224
    views: int = 2
    history: int = 4
    chunk: int = 8
    action_dim: int = 7
    proprio_dim: int = 7
    deep_causal_mask: bool = True
    train_backbone_extras: bool = False
    freeze_blocks_before: int | None = None
    proprio_input: bool = True
    prev_action_input: bool = True
    predictor: PredictorConfig = dataclasses.field(default_factory=PredictorConfig)
    action_head: ActionHeadConfig = dataclasses.field(default_factory=ActionHeadConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)

    def __post_init__(self):
        _positive(self, "image_size", "views", "history", "chunk", "action_dim", "proprio_dim")
        p = self.backbone.patch_size
        if self.image_size % p:
            raise ValueError(
                f"GAMConfig.image_size={self.image_size} must be a multiple of the patch size {p}"
            )
        if self.predictor.num_register_tokens:
            raise ValueError(
                "GAMConfig.predictor.num_register_tokens must be 0: DA3 has no register "
                f"tokens (got {self.predictor.num_register_tokens})"
            )
        split = self.split_layer
        if split >= self.backbone.out_layers[0]:
            raise ValueError(
                f"GAMConfig.backbone.split_layer={split} must come before the first DPT "
                f"out layer {self.backbone.out_layers[0]} (L_s < m_1) so predicted tokens "
                "reach the depth head"
            )
        fb, depth = self.freeze_blocks_before, self.backbone.depth
        if fb is not None and (not isinstance(fb, int) or not split < fb <= depth):
            raise ValueError(
                f"GAMConfig.freeze_blocks_before={fb!r} must be an int in "
                f"(split_layer={split}, backbone.depth={depth}] or None (= split_layer + 1): "
                "blocks up to the split run without gradient and cannot train"
            )

    @property
    def split_layer(self) -> int:
        return self.backbone.default_split

    @property
    def trainable_from(self) -> int:
        """The first trained DA3 block: ``freeze_blocks_before`` or ``split_layer + 1``."""
        fb = self.freeze_blocks_before
        return self.split_layer + 1 if fb is None else fb

    @property
    def grid(self) -> int:
        """Patches per image side."""
        return self.image_size // self.backbone.patch_size

    @property
    def tokens_per_view(self) -> int:
        """Split tokens per view: cls + registers + patches (257 at 224 px)."""
        return 1 + self.predictor.num_register_tokens + self.grid * self.grid

    @property
    def tokens_per_step(self) -> int:
        """Predictor tokens per step: V views + proprio + prev-action."""
        return self.views * self.tokens_per_view + 2

    @property
    def action_head_hidden(self) -> int:
        return self.action_head.hidden or self.backbone.width

    def replace(self, **changes) -> GAMConfig:
        return dataclasses.replace(self, **changes)


def _giant() -> GAMConfig:
    return GAMConfig(name="gam-giant", backbone=get_da3_config("da3-giant"))


def _small() -> GAMConfig:
    return GAMConfig(
        name="gam-small",
        backbone=get_da3_config("da3-small"),
        predictor=PredictorConfig(width=128, depth=2, heads=4, ffn_hidden=512),
    )


def _tiny() -> GAMConfig:
    """The smallest GAM the project runs: DA3-small cut to 10 blocks of width 64 (named
    ``da3-tiny``; no released weights have this shape) and a 1-layer predictor, at 28 px
    with H 2, C 4, no depth loss. It compiles in seconds on a CPU: the tests and the notebooks use it
    (``get_config("gam-tiny", image_size=56, chunk=8)`` for a larger image or chunk)."""
    bb = get_da3_config(
        "da3-small",
        width=64,
        heads=2,
        ffn_hidden=128,
        depth=10,
        alt_start=2,
        out_layers=(3, 5, 7, 9),
        head_features=16,
        head_out_channels=(8, 16, 32, 32),
    )
    return GAMConfig(
        name="gam-tiny",
        backbone=dataclasses.replace(bb, name="da3-tiny"),
        predictor=PredictorConfig(
            width=64, depth=1, heads=2, ffn_hidden=128, language_len=8, language_dim=16
        ),
        # No future-depth loss by default: the cheapest step (turn it on with
        # loss.lambda_depth when the data has depth).
        loss=LossConfig(lambda_depth=0.0),
        image_size=28,
        history=2,
        chunk=4,
    )


_PRESETS = {"gam-giant": _giant, "gam-small": _small, "gam-tiny": _tiny}
CONFIG_NAMES: tuple[str, ...] = tuple(_PRESETS)


def get_config(name: str, **overrides) -> GAMConfig:
    """The preset ``name`` (``gam-giant``, ``gam-small`` or ``gam-tiny``) with top-level
    field overrides."""
    if name not in _PRESETS:
        raise ValueError(f"unknown GAM config {name!r}; choose one of {list(CONFIG_NAMES)}")
    return _PRESETS[name]().replace(**overrides)
