"""GAM assembled: DA3 shallow encoder -> causal future predictor -> DA3 deep blocks on
the predicted next-frame tokens (with the action token) -> action head and depth head.

Params are ``{"da3": {"backbone", "head"}, "predictor": ..., "action_head": ...}``; the T5
encoder is separate (language arrives as cached embeddings, batch stage ``"model"``).

Data flow for one sample with H context steps (shapes without the batch axis):

1. ``encode``: frozen DA3 blocks 0..L_s on all H+1 anchor frames -> (H+1, V, N, D).
2. ``predict``: frames 0..H-1 (+ proprio, previous chunks, language) -> predicted tokens
   of frames 1..H (H, V, N, D) and one action token per step, copied per view.
3. ``decode``: DA3 blocks L_s+1.. over the H*V predicted slots (slot t*V + v), the
   action token inserted after the camera token; optional step-causal global attention;
   readout ``final_norm(x[:, 1])`` -> refined action tokens (H, V, D); optional depth.
4. ``actions``: the action head on either token set -> (H, C, A) normalised actions.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gam_jax.batch import FIELDS, MODEL_FIELDS, OPTIONAL, resolve
from gam_jax.models.da3 import DA3
from gam_jax.models.da3 import scan as da3_scan
from gam_jax.models.gam import losses
from gam_jax.models.gam.action_head import ActionHead
from gam_jax.models.gam.config import GAMConfig
from gam_jax.models.gam.freeze import stop_frozen
from gam_jax.models.gam.predictor import Predictor


@dataclasses.dataclass(frozen=True)
class GAM:
    """GAM for one config; every method is a pure function of params and arrays."""

    config: GAMConfig

    @functools.cached_property
    def da3(self) -> DA3:
        return DA3(self.config.backbone)

    @functools.cached_property
    def predictor(self) -> Predictor:
        return Predictor(self.config)

    @functools.cached_property
    def action_head(self) -> ActionHead:
        return ActionHead(self.config)

    # ------------------------------------------------------------------- init
    def _dummy_predictor_inputs(self, steps: int = 1):
        g = self.config
        c = g.predictor
        tokens = jnp.zeros((1, steps, g.views, g.tokens_per_view, g.backbone.width))
        proprio = jnp.zeros((1, steps, g.proprio_dim))
        prev = jnp.zeros((1, steps, g.chunk, g.action_dim))
        emb = jnp.zeros((1, c.language_len, c.language_dim)) if c.use_language else None
        mask = jnp.ones((1, c.language_len), bool) if c.use_language else None
        return tokens, proprio, prev, emb, mask

    def _init_heads(self, rng: jax.Array) -> dict:
        k1, k2 = jax.random.split(rng)
        g = self.config
        pred = self.predictor.init(k1, *self._dummy_predictor_inputs())["params"]
        tok = jnp.zeros((1, 1, g.views, g.backbone.width))
        head = self.action_head.init(k2, tok)["params"]
        return {"predictor": pred, "action_head": head}

    def init(self, rng: jax.Array) -> dict:
        """Random params (DA3 as its own init, predictor/head like the reference)."""
        k_da3, k_heads = jax.random.split(rng)
        return {"da3": self.da3.init(k_da3), **jax.jit(self._init_heads)(k_heads)}

    def head_param_shapes(self) -> dict:
        """``{"predictor", "action_head"}`` as ShapeDtypeStruct leaves."""
        return jax.eval_shape(self._init_heads, jax.random.key(0))

    def param_shapes(self) -> dict:
        """The params pytree as ShapeDtypeStruct leaves (nothing allocated)."""
        return {"da3": self.da3.param_shapes(), **self.head_param_shapes()}

    # ---------------------------------------------------------------- pieces
    def encode(self, params: dict, images: jax.Array) -> jax.Array:
        """Frozen shallow tokens of (B, F, V, S, S, 3) images -> (B, F, V, N, D) f32."""
        b, f = images.shape[:2]
        flat = images.reshape(b * f, *images.shape[2:])
        tok = self.da3.shallow(params["da3"], flat, self.config.split_layer)
        return jax.lax.stop_gradient(tok.reshape(b, f, *tok.shape[1:]).astype(jnp.float32))

    def predict(
        self,
        params: dict,
        tokens,
        proprio,
        prev_actions,
        language_emb=None,
        language_mask=None,
        step_valid=None,
        view_valid=None,
    ) -> dict:
        """The predictor on context tokens (B, S, V, N, D); see ``Predictor.__call__``."""
        return self.predictor.apply(
            {"params": params["predictor"]},
            tokens,
            proprio,
            prev_actions,
            language_emb,
            language_mask,
            step_valid,
            view_valid,
        )

    def decode(
        self,
        params: dict,
        next_tokens: jax.Array,
        action_tokens: jax.Array,
        step_valid: jax.Array,
        view_valid: jax.Array,
        *,
        depth: bool = False,
    ) -> dict:
        """DA3 deep blocks on the predicted slots.

        Args:
          next_tokens: (B, S, V, N, D) predicted split tokens.
          action_tokens: (B, S, V, D) per-view action tokens.
          step_valid: (B, S) bool; view_valid: (B, S, V) bool.
          depth: also run the frozen depth head on the predicted frames.

        Returns dict: ``refined_tokens`` (B, S, V, D) (zero on invalid slots), and with
        ``depth``: ``depth``, ``depth_conf`` (B, S, V, S_img, S_img).
        """
        g = self.config
        b, s, v, n, d = next_tokens.shape
        slot_valid = (step_valid[:, :, None] & view_valid).reshape(b, s * v)
        step_ids = jnp.asarray(np.repeat(np.arange(s), v), jnp.int32)
        # The reference camera token goes to the first valid slot: slot 0 (t = 0, v = 0)
        # as in the reference unless leading steps are padding.
        ref_slot = jnp.argmax(slot_valid, axis=1).astype(jnp.int32)
        out = self.da3.deep(
            params["da3"],
            next_tokens.reshape(b, s * v, n, d),
            extra_tokens=action_tokens.reshape(b, s * v, 1, d),
            step_ids=step_ids,
            causal_global=g.deep_causal_mask,
            slot_valid=slot_valid,
            split_layer=g.split_layer,
            image_hw=(g.image_size, g.image_size),
            ref_slot=ref_slot,
        )
        refined = out.normed[:, :, 1].reshape(b, s, v, d).astype(jnp.float32)
        res = {"refined_tokens": refined * slot_valid.reshape(b, s, v)[..., None]}
        if depth:
            dep, conf = self.da3.depth_head(params["da3"], out.features, (g.image_size,) * 2)
            res["depth"] = dep.reshape(b, s, v, *dep.shape[2:])
            res["depth_conf"] = conf.reshape(b, s, v, *conf.shape[2:])
        return res

    def actions(self, params: dict, tokens: jax.Array, view_valid=None) -> jax.Array:
        """Action head: (B, S, V, D) tokens, (B, S, V) valid -> (B, S, C, A)."""
        return self.action_head.apply({"params": params["action_head"]}, tokens, view_valid)

    def forward(
        self,
        params: dict,
        tokens,
        proprio,
        prev_actions,
        language_emb=None,
        language_mask=None,
        step_valid=None,
        view_valid=None,
        *,
        depth: bool = False,
    ) -> dict:
        """Predictor + deep decode + both action paths from context tokens.

        Returns the predictor outputs plus ``actions_direct``, ``actions_refine`` (B, S,
        C, A), ``refined_tokens`` and (with ``depth``) the predicted-frame depth.
        """
        b, s, v = tokens.shape[:3]
        step_valid = jnp.ones((b, s), bool) if step_valid is None else step_valid.astype(bool)
        view_valid = jnp.ones((b, s, v), bool) if view_valid is None else view_valid.astype(bool)
        pred = self.predict(
            params,
            tokens,
            proprio,
            prev_actions,
            language_emb,
            language_mask,
            step_valid,
            view_valid,
        )
        dec = self.decode(
            params,
            pred["next_tokens"],
            pred["action_tokens"],
            step_valid,
            view_valid,
            depth=depth,
        )
        slot_valid = step_valid[:, :, None] & view_valid
        return {
            **pred,
            **dec,
            "actions_direct": self.actions(params, pred["action_tokens"], slot_valid),
            "actions_refine": self.actions(params, dec["refined_tokens"], slot_valid),
        }

    # ------------------------------------------------------------------ loss
    def check_batch(self, batch: Mapping[str, Any]) -> tuple[int, int]:
        """Static shape checks of a model-stage batch; returns (B, H)."""
        g = self.config
        if "images" not in batch:
            raise ValueError("batch: missing key 'images'")
        b, f = batch["images"].shape[:2]
        dims = {
            "H": f - 1,
            "V": g.views,
            "C": g.chunk,
            "S": g.image_size,
            "L": g.predictor.language_len,
            "E": g.predictor.language_dim,
        }
        fields = dict(FIELDS)
        if g.predictor.use_language:
            fields.update(MODEL_FIELDS)
        for key, (template, _) in fields.items():
            if key not in batch:
                if key in OPTIONAL:
                    continue
                raise ValueError(f"batch: missing key {key!r}")
            want = (b,) + resolve(template, dims)
            if key in ("proprio",):
                want = want[:-1] + (g.proprio_dim,)
            elif key in ("prev_actions", "actions", "action_dim_mask"):
                want = want[:-1] + (g.action_dim,)
            if tuple(batch[key].shape) != want:
                raise ValueError(
                    f"batch: key {key!r} has shape {tuple(batch[key].shape)}, expected {want}"
                )
        return b, f - 1

    def loss(self, params: dict, batch: Mapping[str, Any], rng: jax.Array | None = None):
        """Training loss of a batched model-stage sample (see gam_jax.batch).

        An optional ``next_frame_mask`` (B, H) bool removes next frames past the episode
        end from L_feat and L_depth. Returns (scalar loss, dict of float32 scalar metrics).
        """
        g = self.config
        lc = g.loss
        b, h = self.check_batch(batch)
        params = stop_frozen(params, g)
        step_valid = batch["step_mask"].astype(bool)
        view_valid = jnp.broadcast_to(batch["view_mask"].astype(bool)[:, None], (b, h, g.views))
        slot_valid = step_valid[:, :, None] & view_valid
        # Targets of next frames: optionally minus those past the episode end (where the
        # data repeats the last frame), like the reference's transition_loss_mask.
        next_valid = slot_valid
        if "next_frame_mask" in batch:
            next_valid = next_valid & batch["next_frame_mask"].astype(bool)[:, :, None]

        tokens = self.encode(params, batch["images"])  # (B, H+1, V, N, D)
        context, target = tokens[:, :h], tokens[:, 1:]
        prev = batch["prev_actions"].astype(jnp.float32)
        if lc.prev_action_drop > 0:
            if rng is None:
                raise ValueError("LossConfig.prev_action_drop > 0 needs an rng")
            drop = jax.random.bernoulli(rng, lc.prev_action_drop, (b, h))
            if not lc.prev_action_drop_first:
                drop = drop.at[:, 0].set(False)
            prev = jnp.where(drop[:, :, None, None], 0.0, prev)
        lang = (batch.get("language_emb"), batch.get("language_mask"))
        use_depth = lc.lambda_depth > 0 and "depth" in batch
        out = self.forward(
            params,
            context,
            batch["proprio"],
            prev,
            *lang,
            step_valid,
            view_valid,
            depth=use_depth,
        )

        metrics: dict[str, jax.Array] = {}
        act_mask = (
            step_valid[:, :, None, None]
            & batch["action_pad_mask"].astype(bool)[..., None]
            & batch["action_dim_mask"].astype(bool)[:, None, None, :]
        )
        target_actions = batch["actions"].astype(jnp.float32)
        direct = losses.action_l1(out["actions_direct"], target_actions, act_mask)
        refine = losses.action_l1(out["actions_refine"], target_actions, act_mask)
        l_act = lc.lambda_action_direct * direct + lc.lambda_action_refine * refine
        metrics.update(loss_action=l_act, loss_action_direct=direct, loss_action_refine=refine)

        pred_tok, tgt_tok = out["next_tokens"], target
        if lc.feat_target == "delta":
            pred_tok, tgt_tok = pred_tok - context, tgt_tok - context
        l_feat = losses.feature_loss(pred_tok, tgt_tok, next_valid, lc.feat_loss)
        # The copy-the-current-frame baseline, to read L_feat against.
        copy = context if lc.feat_target == "future" else jnp.zeros_like(context)
        metrics["loss_feat"] = l_feat
        metrics["loss_feat_copy_baseline"] = losses.feature_loss(
            copy, tgt_tok, next_valid, lc.feat_loss
        )

        l_depth = jnp.zeros((), jnp.float32)
        if use_depth:
            l_depth, dm = self._depth_loss(out, batch, next_valid)
            metrics.update(dm)
        metrics["loss_depth"] = l_depth

        l_prop = jnp.zeros((), jnp.float32)
        if lc.lambda_proprio > 0 and h > 1:
            # Step s predicts proprio of frame s+1; the batch has it for s < H-1 only.
            pmask = (step_valid[:, :-1] & step_valid[:, 1:])[..., None]
            l_prop = losses.masked_mean(
                jnp.abs(out["next_proprio"][:, :-1] - batch["proprio"][:, 1:]), pmask
            )
        metrics["loss_proprio"] = l_prop

        total = (
            lc.lambda_action * l_act
            + lc.lambda_feat * l_feat
            + lc.lambda_depth * l_depth
            + lc.lambda_proprio * l_prop
        )
        metrics["loss"] = total
        return total, metrics

    def _depth_loss(self, out, batch, slot_valid):
        lc = self.config.loss
        depth = batch["depth"].astype(jnp.float32)
        mask = batch.get("depth_mask")
        mask = jnp.isfinite(depth) & (depth > 0) if mask is None else mask.astype(bool)
        # Padded steps and missing views neither get a loss nor shape the scene scale.
        mask = mask & slot_valid[..., None, None]
        mode = lc.depth_scale
        has_geom = "intrinsics" in batch and "extrinsics" in batch
        if mode == "pointmap" and not has_geom:
            if lc.depth_scale_without_geometry == "error":
                raise ValueError(
                    "batch has 'depth' but no 'intrinsics'/'extrinsics' for the pointmap "
                    "scene scale (set loss.depth_scale_without_geometry='median')"
                )
            mode = "median"
        if mode == "pointmap":
            scale = losses.scene_scale_pointmap(
                depth, mask, batch["intrinsics"], batch["extrinsics"], lc.depth_scale_min
            )
            # Samples whose cameras are all unknown (all-zero K / extrinsics in the data).
            median = losses.scene_scale_median(depth, mask, lc.depth_scale_min)
            scale = jnp.where(jnp.isnan(scale), median, scale)
        elif mode == "median":
            scale = losses.scene_scale_median(depth, mask, lc.depth_scale_min)
        else:
            scale = jnp.ones(depth.shape[:1], jnp.float32)
        scale = jax.lax.stop_gradient(scale)
        target = depth / scale[:, None, None, None, None]
        pred = out["depth"]
        if lc.depth_loss == "l1_grad":
            loss, m = losses.depth_l1_grad(pred, target, mask, lc.depth_grad_weight)
        elif lc.depth_loss == "conf":
            loss, m = losses.depth_confidence(
                pred, out["depth_conf"], target, mask, lc.depth_grad_weight, lc.depth_conf_weight
            )
        else:
            loss, m = losses.depth_scale_shift_invariant(
                pred, target, mask, lc.ssi_scales, lc.depth_grad_weight
            )
        return loss, {**m, "depth_scene_scale": jnp.mean(scale)}


# ------------------------------------------------------------ module-level API
def init(config: GAMConfig, rng: jax.Array) -> dict:
    """Random GAM params for ``config``."""
    return GAM(config).init(rng)


def loss(params: dict, batch: Mapping[str, Any], rng: jax.Array | None, config: GAMConfig):
    """``GAM(config).loss``; ``functools.partial(loss, config=cfg)`` is (params, batch, rng)."""
    return GAM(config).loss(params, batch, rng)


def stack_blocks(params: dict, config: GAMConfig) -> dict:
    """GAM params (or a tree laid out like them) -> ``config.backbone.scan``'s layout.

    Only ``da3/backbone/blocks_{i}`` move (into ``scan_{first}_{last}`` stacks, see
    gam_jax.models.da3.scan); checkpoints and importers keep the per-block names.
    """
    return {**params, "da3": da3_scan.stack_blocks(params["da3"], config.backbone)}


def unstack_blocks(params: dict, config: GAMConfig) -> dict:
    """The inverse of :func:`stack_blocks` (before saving a checkpoint or a policy)."""
    return {**params, "da3": da3_scan.unstack_blocks(params["da3"], config.backbone)}


def param_counts(config: GAMConfig) -> dict[str, int]:
    """Parameter counts from shapes (nothing allocated): per part, total and trainable."""
    from gam_jax.models.gam.freeze import trainable_mask

    shapes = GAM(config).param_shapes()

    def count(tree) -> int:
        return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(tree)))

    mask = trainable_mask(shapes, config)
    trainable = sum(
        int(np.prod(x.shape))
        for x, m in zip(
            jax.tree_util.tree_leaves(shapes), jax.tree_util.tree_leaves(mask), strict=True
        )
        if m
    )
    return {
        "backbone": count(shapes["da3"]["backbone"]),
        "depth_head": count(shapes["da3"]["head"]),
        "predictor": count(shapes["predictor"]),
        "action_head": count(shapes["action_head"]),
        "total": count(shapes),
        "trainable": trainable,
    }
