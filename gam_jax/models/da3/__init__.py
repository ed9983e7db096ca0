"""Depth Anything 3 (any-view presets) in Flax Linen, exact to the PyTorch package.

API: a small frozen class ``DA3(config)`` whose methods are pure functions of a params
pytree ``{"backbone": ..., "head": ...}`` (load one with
``gam_jax.weights.da3.load_da3``, or make random ones with ``init(config, rng)``)::

    from gam_jax.models.da3 import DA3, get_config, init

    cfg = get_config("da3-giant", dtype="bfloat16", attn_impl="cudnn")
    da3 = DA3(cfg)
    params = init(cfg, jax.random.key(0))
    out = jax.jit(da3.forward)(params, images)       # images (B, V, H, W, 3)
    out.depth, out.depth_conf                          # (B, V, H, W)

GAM's split (slot s = t V + v over T timesteps and V views)::

    tok = da3.shallow(params, images)                  # (B, V, 1+P, D), blocks 0..L_s
    out = da3.deep(params, tok_slots,                  # tok_slots (B, S, 1+P, D)
                   extra_tokens=action_tok,            # (B, S, 1, D) after token 0
                   step_ids=steps, causal_global=True, slot_valid=valid)
    action_readout = out.normed[:, :, 1]               # (B, S, D)
    depth, conf = da3.depth_head(params, out.features, (H, W))

Behaviour worth knowing:

* ``split_layer`` (L_s, static) defaults to ``config.split_layer`` or ``alt_start - 1``
  (12 for giant). For L_s < alt_start, ``deep`` overwrites token 0 of every slot by the
  camera token before block alt_start: reference entry for slot 0 only, entry 1 for
  every other slot (GAM's reference ``_build_camera_tokens``). For L_s >= alt_start
  ``shallow`` already wrote it (reference entry on view 0 of the call, global blocks
  across the call's views) and ``deep`` leaves token 0 alone, like the reference's
  ``_propagate_and_predict_impl`` resuming after a DA3 out layer. ``deep`` returns
  features only for out layers after L_s, so ``depth_head`` needs L_s < out_layers[0]
  (the paper drops the depth loss for later splits).
* Extra tokens get RoPE position (0, 0) in local and global blocks and are excluded from
  the head's features. ``causal_global`` masks keys at later steps in global blocks
  only; ``slot_valid`` masks padded slots as keys (equivalent to the reference's
  compaction of prefix-valid steps, for the valid slots).
* ``forward`` with V >= 3 picks the reference view like the package
  (``config.ref_view_strategy``, default ``saddle_balanced``, from the cls tokens
  entering block alt_start - 1) and gives it the reference camera token in place, which
  equals the package's reorder/restore because global attention is view-symmetric. With
  V <= 2, or strategy ``first``, the reference is view 0 and
  ``deep(shallow(x)).features == forward(x).features``.
* ``attn_impl`` ("xla" | "cudnn") goes to ``gam_jax.nn.attention`` in every block;
  ``param_dtype`` / ``dtype`` set backbone storage / compute dtypes; the head runs in
  ``head_dtype`` (float32 by default). Softmax and LayerNorm statistics are float32.
* Training memory: ``remat`` ("none" | "dots_saveable" | "full") checkpoints each block;
  ``scan=True`` runs runs of identical blocks as ``lax.scan`` over stacked params
  (``stack_blocks`` / ``unstack_blocks`` convert from / to the per-block names that
  checkpoints and importers use; :mod:`.scan` gives the layout).
"""

from gam_jax.models.da3.config import CONFIG_NAMES, DA3Config, get_config
from gam_jax.models.da3.model import DA3, DA3Output, DeepOutput, init, preprocess
from gam_jax.models.da3.remat import REMAT_POLICIES
from gam_jax.models.da3.scan import scan_segments, stack_blocks, unstack_blocks

__all__ = [
    "CONFIG_NAMES",
    "DA3",
    "REMAT_POLICIES",
    "DA3Config",
    "DA3Output",
    "DeepOutput",
    "get_config",
    "init",
    "preprocess",
    "scan_segments",
    "stack_blocks",
    "unstack_blocks",
]
