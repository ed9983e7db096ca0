"""Model FLOPs of GAM, counted from the config (XLA's ``cost_analysis`` undercounts
rematerialised and scanned programs, so MFU is computed from these numbers).

Matmuls count ``2 m n k``; attention counts ``Q K^T`` and ``P V`` over every query-key
pair (masked pairs included: the kernels compute them). Training counts forward + 2x
backward for the trained parts (deep blocks, predictor, action head), forward only for
the frozen shallow encoder, and forward + input-gradient (2x) for the frozen depth head.
"""

from __future__ import annotations

import functools

from gam_jax.models.gam.config import GAMConfig

# Dense bf16 peak per chip (vendor datasheets), by a substring of device_kind.
PEAK_BF16 = {
    "H100": 989e12,
    "H200": 989e12,
    "GH200": 989e12,
    "A100": 312e12,
    "TPU v4": 275e12,
    "TPU v5 lite": 197e12,
    "TPU v5e": 197e12,
    "TPU v5p": 459e12,
    "TPU v5": 459e12,
    "TPU v6": 918e12,
}


def peak_flops(device) -> float | None:
    """The device's dense bf16 peak FLOP/s, or None when unknown (CPUs)."""
    kind = getattr(device, "device_kind", "")
    for name, value in sorted(PEAK_BF16.items(), key=lambda kv: -len(kv[0])):
        if name in kind:
            return value
    return None


def _vit_block(tokens: int, seq: int, d: int, ffn: str, hidden: int) -> float:
    """One DA3 block over ``tokens`` tokens attending in sequences of ``seq``."""
    proj = 2 * tokens * d * (3 * d + d)
    ffn_mults = 3 if ffn == "swiglu" else 2  # w12 (2 hidden) + w3, or fc1 + fc2
    mlp = 2 * tokens * d * hidden * ffn_mults
    attn = 4 * tokens * seq * d
    return proj + mlp + attn


def shallow_flops(cfg: GAMConfig, frames: int) -> float:
    """Patch embedding + blocks 0..L_s on ``frames`` x V images."""
    b = cfg.backbone
    n = cfg.tokens_per_view
    imgs = frames * cfg.views
    patch = 2 * imgs * (n - 1) * b.patch_size**2 * 3 * b.width
    blocks = (cfg.split_layer + 1) * _vit_block(imgs * n, n, b.width, b.ffn, b.ffn_hidden)
    return patch + blocks


def deep_flops(cfg: GAMConfig, steps: int) -> float:
    """DA3 blocks after the split on ``steps`` x V predicted slots (+1 action token)."""
    b = cfg.backbone
    n = cfg.tokens_per_view + 1
    slots = steps * cfg.views
    total = 0.0
    for i in range(cfg.split_layer + 1, b.depth):
        seq = slots * n if b.is_global(i) else n
        total += _vit_block(slots * n, seq, b.width, b.ffn, b.ffn_hidden)
    return total


def predictor_flops(cfg: GAMConfig, steps: int) -> float:
    """The causal future predictor over ``steps`` step blocks (+ the language prefix)."""
    p = cfg.predictor
    w, d = p.width, cfg.backbone.width
    lang = p.language_len if (p.use_language and p.language_mode == "prefix") else 0
    t = lang + steps * cfg.tokens_per_step
    visual = steps * cfg.views * cfg.tokens_per_view
    block = 2 * t * w * 4 * w + 2 * t * w * p.ffn_hidden * 3 + 4 * t * t * w
    if p.use_language and p.language_mode == "cross_attn":
        block += 2 * (t * w * 2 * w) + 4 * t * p.language_len * w
    io = 2 * visual * (d * w + w * w) + 2 * visual * w * d  # in-projection, visual out
    io += 2 * lang * p.language_dim * w
    return p.depth * block + io


def action_head_flops(cfg: GAMConfig, steps: int) -> float:
    h = cfg.action_head_hidden
    d = cfg.backbone.width
    per = 2 * d * h + cfg.action_head.num_blocks * 2 * h * h + 2 * h * cfg.chunk * cfg.action_dim
    return 2 * steps * per  # direct and refine paths


@functools.cache
def depth_head_flops(cfg: GAMConfig) -> float:
    """Matmul + conv FLOPs of the DPT head on one slot, counted from its jaxpr.

    Shapes only, no backend: ``Lowered.cost_analysis()`` is ``None`` on the GPU (and on
    the CPU it adds elementwise work), so it is not used.
    """
    import jax
    import jax.numpy as jnp

    from gam_jax.models.da3 import DA3
    from gam_jax.utils.flops import count_flops

    da3 = DA3(cfg.backbone)
    shapes = da3.param_shapes()
    p = cfg.grid * cfg.grid
    feats = [jax.ShapeDtypeStruct((1, 1, p, 2 * cfg.backbone.width), jnp.float32)] * 4
    side = (cfg.image_size, cfg.image_size)
    return float(count_flops(lambda prm, f: da3.depth_head(prm, f, side), shapes, feats).total)


def train_flops_per_sample(cfg: GAMConfig, history: int | None = None, depth: bool = True) -> float:
    """Model FLOPs of one training sample (forward + backward as described above)."""
    h = history or cfg.history
    trained = deep_flops(cfg, h) + predictor_flops(cfg, h) + action_head_flops(cfg, h)
    total = shallow_flops(cfg, h + 1) + 3 * trained
    if depth and cfg.loss.lambda_depth > 0:
        total += 2 * depth_head_flops(cfg) * h * cfg.views
    return total


def rollout_flops(cfg: GAMConfig, history: int = 1, depth: bool = False) -> float:
    """FLOPs of one policy call (a full window of ``history`` steps, no cache reuse):
    shallow encoder on the newest frame, predictor, deep blocks, action head."""
    h = history
    total = shallow_flops(cfg, 1) + predictor_flops(cfg, h) + deep_flops(cfg, h)
    total += action_head_flops(cfg, h) / 2
    if depth:
        total += depth_head_flops(cfg) * h * cfg.views
    return total
