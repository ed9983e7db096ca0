"""The DA3 network as pure functions over a params pytree, split for GAM.

``DA3(config)`` holds only the (static) config; every method is a pure function of
``params`` and arrays, so ``jax.jit(da3.forward)`` and ``jax.grad`` work directly.
Params are ``{"backbone": {...}, "head": {...}}`` with names mirroring the PyTorch
modules (see :mod:`gam_jax.weights.da3` for the exact mapping).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from gam_jax.models.da3.config import REF_SELECTION_MIN_VIEWS, DA3Config
from gam_jax.models.da3.dpt import DualDPT
from gam_jax.models.da3.interp import pos_embed_matrices
from gam_jax.models.da3.ref_view import select_reference_view
from gam_jax.models.da3.remat import remat
from gam_jax.models.da3.rope import global_positions, local_positions
from gam_jax.models.da3.scan import Segment, is_stacked, scan_segments, stack_blocks
from gam_jax.models.da3.vit import LN_EPS, Block, PatchEmbed, layer_norm
from gam_jax.nn.sharding import constrain

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@struct.dataclass
class DeepOutput:
    """What :meth:`DA3.deep` returns (a pytree; the two ints are static).

    Attributes:
      tokens: (B, S, 1+E+P, D) after the last block; token 0 camera, 1..E extra tokens.
      normed: (B, S, 1+E+P, D) ``tokens`` through the backbone's final LayerNorm (GAM's
        action readout is ``normed[:, :, 1]``).
      features: one (B, S, P, 2D) array per out layer after the split, exactly the
        head's input: ``concat(local stream, LN(current stream))`` over patch tokens.
      camera_tokens: one (B, S, 2D) array per out layer: ``concat(local, current)``
        of token 0, not normalised (what the package's camera decoder reads).
      feature_layers: the block index of each entry of ``features``.
      n_extra: E.
    """

    tokens: jax.Array
    normed: jax.Array
    features: tuple[jax.Array, ...]
    camera_tokens: tuple[jax.Array, ...]
    feature_layers: tuple[int, ...] = struct.field(pytree_node=False)
    n_extra: int = struct.field(pytree_node=False, default=0)


@struct.dataclass
class DA3Output:
    """What :meth:`DA3.forward` returns.

    Attributes:
      depth, depth_conf: (B, V, H, W) float32 (``exp`` and ``exp + 1``).
      ray, ray_conf: (B, V, 8 H/14, 8 W/14, 6) and (B, V, 8 H/14, 8 W/14).
      features: 4 x (B, V, P, 2D) head inputs; camera_tokens: 4 x (B, V, 2D).
      ref_view: int32 (B,) the view that got the reference camera token.
    """

    depth: jax.Array
    depth_conf: jax.Array
    ray: jax.Array
    ray_conf: jax.Array
    features: tuple[jax.Array, ...]
    camera_tokens: tuple[jax.Array, ...]
    ref_view: jax.Array


class _BlockInputs(NamedTuple):
    """Per-call block inputs shared by every block of a :meth:`DA3._run`."""

    local_pos: jax.Array  # int (N, 2)
    global_pos: jax.Array  # int (S N, 2)
    key_valid: jax.Array | None  # bool (B, 1, 1, S N)
    token_steps: jax.Array | None  # int (B, S N) or (S N,)


def _dt(name: str):
    return jnp.dtype(name)


def preprocess(images: jax.Array, patch_size: int = 14) -> jax.Array:
    """ImageNet-normalises (B, V, H, W, 3) uint8 (0..255) or float (0..1) images.

    Returns:
      float32 (B, V, H, W, 3).
    """
    if images.ndim != 5 or images.shape[-1] != 3:
        raise ValueError(f"DA3 images must be (B, V, H, W, 3), got shape {tuple(images.shape)}")
    h, w = images.shape[2:4]
    if h % patch_size or w % patch_size:
        raise ValueError(
            f"DA3 image height and width must be multiples of {patch_size}, got H={h}, W={w}"
        )
    if images.dtype == jnp.uint8:
        x = images.astype(jnp.float32) / 255.0
    elif jnp.issubdtype(images.dtype, jnp.floating):
        x = images.astype(jnp.float32)
    else:
        raise ValueError(f"DA3 images must be uint8 or float, got dtype {images.dtype}")
    mean = jnp.asarray(IMAGENET_MEAN, jnp.float32)
    std = jnp.asarray(IMAGENET_STD, jnp.float32)
    return (x - mean) / std


@dataclasses.dataclass(frozen=True)
class DA3:
    """DA3 backbone + DualDPT head; see the package docstring for the split API."""

    config: DA3Config

    # ---- modules (static, built from the config) -------------------------------------

    @functools.cached_property
    def _blocks(self) -> tuple[Block, ...]:
        c = self.config
        return tuple(
            Block(
                width=c.width,
                heads=c.heads,
                ffn=c.ffn,
                ffn_hidden=c.ffn_hidden,
                qk_norm=i >= c.alt_start,
                rope_freq=c.rope_freq if i >= c.alt_start else None,
                attn_impl=c.attn_impl,
                dtype=_dt(c.dtype),
                param_dtype=_dt(c.param_dtype),
            )
            for i in range(c.depth)
        )

    @functools.cached_property
    def _patch_embed(self) -> PatchEmbed:
        c = self.config
        return PatchEmbed(c.width, c.patch_size, _dt(c.dtype), _dt(c.param_dtype))

    @functools.cached_property
    def _norm(self):
        c = self.config
        return layer_norm(LN_EPS, _dt(c.dtype), _dt(c.param_dtype), None)

    @functools.cached_property
    def _head(self) -> DualDPT:
        c = self.config
        return DualDPT(
            dim_in=2 * c.width,
            features=c.head_features,
            out_channels=tuple(c.head_out_channels),
            patch_size=c.patch_size,
            dtype=_dt(c.head_dtype),
            param_dtype=_dt(c.head_dtype),
        )

    # ---- init ------------------------------------------------------------------------

    def param_shapes(self) -> dict:
        """The params pytree as ``jax.ShapeDtypeStruct`` leaves (nothing allocated).

        With ``config.scan`` the blocks are in the stacked layout (:mod:`.scan`).
        """
        shapes = self._block_param_shapes()
        if self.config.scan:
            return jax.eval_shape(lambda t: stack_blocks(t, self.config), shapes)
        return shapes

    def _block_param_shapes(self) -> dict:
        return jax.eval_shape(self._flax_init, jax.random.key(0))

    def _flax_init(self, rng: jax.Array) -> dict:
        c = self.config
        pdt = _dt(c.param_dtype)
        keys = jax.random.split(rng, c.depth + 4)
        d = c.width
        x = jnp.zeros((1, 4, d), _dt(c.dtype))
        backbone = {
            "cls_token": jnp.zeros((d,), pdt),
            "camera_token": jnp.zeros((2, d), pdt),
            "pos_embed": jnp.zeros((1 + c.pos_grid**2, d), pdt),
            "patch_embed": self._patch_embed.init(
                keys[0], jnp.zeros((1, c.patch_size, c.patch_size, 3), _dt(c.dtype))
            )["params"],
            "norm": self._norm.init(keys[1], x)["params"],
        }
        pos = jnp.zeros((4, 2), jnp.int32)
        for i, blk in enumerate(self._blocks):
            backbone[f"blocks_{i}"] = blk.init(keys[4 + i], x, pos)["params"]
        feats = [jnp.zeros((1, 4, 2 * d), _dt(c.head_dtype))] * 4
        head = self._head.init(keys[2], feats, (2, 2), (28, 28))["params"]
        return {"backbone": backbone, "head": head}

    def init(self, rng: jax.Array) -> dict:
        """Random params; see :func:`init`. Same values with and without ``scan``."""
        # Filled on the host from the abstract tree: compiling Linen's initialisers for
        # ~500 tensors takes XLA longer (tens of seconds on CPU) than numpy needs.
        seed = int(jax.random.randint(rng, (), 0, np.iinfo(np.int32).max))
        gen = np.random.default_rng(seed)

        def fill(path, leaf):
            name = jax.tree_util.keystr(path, simple=True, separator="/")
            last = name.rsplit("/", 1)[-1]
            shape = leaf.shape
            if last == "kernel":
                fan_in = int(np.prod(shape[:-1]))
                val = gen.standard_normal(shape, np.float32) / np.sqrt(fan_in)
            elif last == "camera_token":
                val = gen.standard_normal(shape, np.float32)  # torch.randn in DinoV2
            elif last == "pos_embed":
                val = 0.02 * gen.standard_normal(shape, np.float32)
            elif last in ("scale", "ls1", "ls2"):
                val = np.ones(shape, np.float32)  # DA3 builds LayerScale with init 1.0
            else:  # biases, cls_token
                val = np.zeros(shape, np.float32)
            return jnp.asarray(val, leaf.dtype)

        params = jax.tree_util.tree_map_with_path(fill, self._block_param_shapes())
        return stack_blocks(params, self.config) if self.config.scan else params

    # ---- pieces ----------------------------------------------------------------------

    def _grid(self, image_hw: tuple[int, int]) -> tuple[int, int]:
        p = self.config.patch_size
        h, w = image_hw
        if h % p or w % p:
            raise ValueError(f"image size {(h, w)} is not a multiple of the patch size {p}")
        return h // p, w // p

    def _pos_embed(self, table: jax.Array, grid_hw: tuple[int, int]) -> jax.Array:
        g = self.config.pos_grid
        table = table.astype(jnp.float32)
        mats = pos_embed_matrices(g, *grid_hw)
        if mats is None:
            return table
        rows, cols = (jnp.asarray(m) for m in mats)
        patch = table[1:].reshape(g, g, -1)
        patch = jnp.einsum("yi,xj,ijd->yxd", rows, cols, patch, precision=jax.lax.Precision.HIGHEST)
        return jnp.concatenate([table[:1], patch.reshape(-1, table.shape[-1])], axis=0)

    def embed(self, params: dict, images: jax.Array) -> jax.Array:
        """Patch embedding + cls token + position embedding.

        Args:
          images: (B, V, H, W, 3) uint8 or float in [0, 1].

        Returns:
          (B, V, 1+P, D) in the compute dtype, P = (H/14) (W/14).
        """
        c = self.config
        bp = params["backbone"]
        x = preprocess(images, c.patch_size)
        b, v, h, w, _ = x.shape
        grid = self._grid((h, w))
        tok = self._patch_embed.apply({"params": bp["patch_embed"]}, x.reshape(b * v, h, w, 3))
        cls = jnp.broadcast_to(bp["cls_token"].astype(tok.dtype), (b * v, 1, c.width))
        tok = jnp.concatenate([cls, tok], axis=1)
        tok = tok + self._pos_embed(bp["pos_embed"], grid).astype(tok.dtype)
        return tok.reshape(b, v, -1, c.width)

    def camera_tokens(self, params: dict, batch: int, slots: int, ref_slot=None) -> jax.Array:
        """Learned camera tokens per slot: entry 0 for the reference slot, 1 elsewhere.

        Args:
          ref_slot: int (B,) reference slot per sample; None = slot 0.

        Returns:
          (B, S, D).
        """
        cam = params["backbone"]["camera_token"]
        if ref_slot is None:
            is_ref = jnp.zeros((batch, slots), bool).at[:, 0].set(True)
        else:
            is_ref = jnp.arange(slots)[None, :] == ref_slot[:, None]
        return jnp.where(is_ref[..., None], cam[0], cam[1]).astype(_dt(self.config.dtype))

    def _final_norm(self, params: dict, x: jax.Array) -> jax.Array:
        return self._norm.apply({"params": params["backbone"]["norm"]}, x)

    def _run(
        self,
        params: dict,
        x: jax.Array,
        *,
        start: int,
        stop: int,
        grid_hw: tuple[int, int],
        n_extra: int = 0,
        cam: jax.Array | None = None,
        token_steps: jax.Array | None = None,
        key_valid: jax.Array | None = None,
        collect: bool = False,
    ):
        """Blocks ``start .. stop-1`` on slot tokens x (B, S, N, D), N = 1 + E + P.

        Token 0 is overwritten by ``cam`` (B, S, D) just before block alt_start. Local
        blocks attend within a slot, global blocks across all slots of a sample, with
        ``token_steps`` (B, S N) step ids and ``key_valid`` (B, 1, 1, S N) key mask.
        With ``config.scan`` every segment of :mod:`.scan` inside the range is one
        ``lax.scan``; blocks of a segment the range cuts run one by one.
        """
        c = self.config
        bp = params["backbone"]
        self._check_layout(bp)
        s, n = x.shape[1:3]
        n_special = 1 + n_extra
        ctx = _BlockInputs(
            jnp.asarray(local_positions(*grid_hw, n_special)),
            jnp.asarray(np.tile(global_positions(*grid_hw, n_special), (s, 1))),
            key_valid,
            token_steps,
        )
        state = (x, x)  # (current stream, output of the last local block)
        feats, cams, layers = [], [], []
        for piece in self._pieces(start, stop):
            first = piece.start if isinstance(piece, Segment) else piece
            if first == c.alt_start and cam is not None:
                state = tuple(t.at[:, :, 0].set(cam.astype(t.dtype)) for t in state)
            if isinstance(piece, Segment):
                state = self._scan_segment(piece, bp[piece.name], state, ctx)
                last = piece.stop - 1
            else:
                state = self._block(piece, self._params_of(bp, piece), state, ctx)
                last = piece
            if collect and last in c.out_layers:
                x, local = state
                patches = slice(n_special, None)
                normed = self._final_norm(params, x[:, :, patches])
                feats.append(jnp.concatenate([local[:, :, patches], normed], axis=-1))
                cams.append(jnp.concatenate([local[:, :, 0], x[:, :, 0]], axis=-1))
                layers.append(last)
        return state[0], tuple(feats), tuple(cams), tuple(layers)

    def _pieces(self, start: int, stop: int) -> list:
        """What :meth:`_run` runs: block indices, or whole segments with ``scan``."""
        if not self.config.scan:
            return list(range(start, stop))
        out = []
        for seg in scan_segments(self.config):
            if start <= seg.start and seg.stop <= stop:
                out.append(seg)
            else:
                out.extend(range(max(seg.start, start), min(seg.stop, stop)))
        return out

    def _check_layout(self, bp: dict) -> None:
        c = self.config
        if c.scan and not is_stacked(bp):
            raise ValueError(
                "DA3Config.scan=True needs stacked block params (backbone/scan_*); these "
                "are per-block (backbone/blocks_*): convert them with "
                "gam_jax.models.da3.stack_blocks(params, config)"
            )
        if not c.scan and is_stacked(bp):
            raise ValueError(
                "these DA3 params are stacked (backbone/scan_*) but DA3Config.scan is "
                "False: set scan=True or convert them with unstack_blocks(params, config)"
            )

    def _params_of(self, bp: dict, i: int) -> dict:
        """Block i's params from either layout (a slice of its stack under ``scan``)."""
        if not self.config.scan:
            return bp[f"blocks_{i}"]
        for seg in scan_segments(self.config):
            if seg.start <= i < seg.stop:
                kind = seg.kinds[(i - seg.start) % seg.period]
                r = seg.blocks(kind).index(i)
                return jax.tree.map(lambda a: a[r], bp[seg.name][kind])
        raise AssertionError(f"block {i} is in no segment")

    def _block(self, i: int, p: dict, state, ctx: _BlockInputs, *, in_scan: bool = False):
        """Block i on state = (x, local), each (B, S, N, D); returns the new state."""
        c = self.config
        x, local = state
        b, s, n, d = x.shape
        rope = i >= c.alt_start

        def apply(p, t, pos, mask, steps):
            return self._blocks[i].apply({"params": p}, t, pos, mask=mask, step_ids=steps)

        fn = remat(apply, c.remat, in_scan=in_scan)
        if c.is_global(i):
            pos = ctx.global_pos if rope else None
            y = fn(p, x.reshape(b, s * n, d), pos, ctx.key_valid, ctx.token_steps)
            # Block boundary: pinned to the trainer's batch axes (no-op outside training).
            return constrain(y.reshape(b, s, n, d)), local
        pos = ctx.local_pos if rope else None
        y = constrain(fn(p, x.reshape(b * s, n, d), pos, None, None).reshape(b, s, n, d))
        return y, y

    def _scan_segment(self, seg: Segment, group: dict, state, ctx: _BlockInputs):
        """One ``lax.scan`` over the repeats of ``seg`` with its stacked params."""

        def body(state, p):
            for j, kind in enumerate(seg.kinds):
                state = self._block(seg.start + j, p[kind], state, ctx, in_scan=True)
            return state, None

        return jax.lax.scan(body, state, group)[0]

    # ---- the split API ---------------------------------------------------------------

    def _split(self, split_layer: int | None) -> int:
        c = self.config
        split = c.default_split if split_layer is None else int(split_layer)
        # -1 (no shallow blocks) is allowed: deep() then runs the whole stack on embed().
        if not -1 <= split < c.depth:
            raise ValueError(f"split_layer must be in [-1, {c.depth}), got {split}")
        return split

    def shallow(self, params: dict, images: jax.Array, split_layer: int | None = None):
        """GAM's observation encoder: patch embed + blocks ``0 .. split_layer``.

        Args:
          images: (B, V, H, W, 3) uint8 or float in [0, 1]; H, W multiples of 14.
          split_layer: last block run (static int); None = config default
            (``alt_start - 1``: tokens before any camera-token overwrite).

        Returns:
          (B, V, 1+P, D). For split_layer >= alt_start the camera token was already
          written (reference entry on view 0) and global blocks mixed the V views.
        """
        split = self._split(split_layer)
        x = self.embed(params, images)
        cam = None
        if split >= self.config.alt_start:
            cam = self.camera_tokens(params, x.shape[0], x.shape[1])
        grid = self._grid(images.shape[2:4])
        return self._run(params, x, start=0, stop=split + 1, grid_hw=grid, cam=cam)[0]

    def deep(
        self,
        params: dict,
        tokens: jax.Array,
        *,
        extra_tokens: jax.Array | None = None,
        step_ids: jax.Array | None = None,
        causal_global: bool = False,
        slot_valid: jax.Array | None = None,
        split_layer: int | None = None,
        image_hw: tuple[int, int] | None = None,
        ref_slot: jax.Array | None = None,
    ) -> DeepOutput:
        """GAM's deep decoder: blocks ``split_layer + 1 .. depth - 1`` over S slots.

        Args:
          tokens: (B, S, 1+P, D) split-layer tokens per slot (GAM: slot s = t V + v).
          extra_tokens: optional (B, S, E, D) inserted after token 0 (RoPE (0, 0)),
            e.g. GAM's action token (E = 1).
          step_ids: int (S,) or (B, S) step of each slot, used with causal_global.
          causal_global: global blocks let a query at step t see keys at steps <= t.
          slot_valid: optional bool (B, S); False slots are masked out as keys of
            global attention (padded steps). Their own outputs are not meaningful.
          split_layer: static; None = config default. When split_layer < alt_start,
            token 0 of each slot is overwritten by the camera token before block
            alt_start (reference entry for slot 0 only, entry 1 for every other
            slot); from alt_start on the tokens already carry it and are left alone.
          image_hw: (H, W) in pixels; None = square patch grid inferred from P.
          ref_slot: optional int (B,) slot given the reference camera token.

        Returns:
          :class:`DeepOutput`; ``features`` has the out layers after the split (all 4
          for split_layer < out_layers[0], which :meth:`depth_head` needs).
        """
        c = self.config
        split = self._split(split_layer)
        if tokens.ndim != 4 or tokens.shape[-1] != c.width:
            raise ValueError(
                f"deep tokens must be (B, S, 1+P, {c.width}), got {tuple(tokens.shape)}"
            )
        b, s, n, _ = tokens.shape
        grid = self._grid(image_hw) if image_hw is not None else self._square_grid(n - 1)
        if grid[0] * grid[1] != n - 1:
            raise ValueError(f"tokens have {n - 1} patches but image_hw {image_hw} gives {grid}")
        x = tokens.astype(_dt(c.dtype))
        n_extra = 0
        if extra_tokens is not None:
            if (
                extra_tokens.ndim != 4
                or extra_tokens.shape[:2] != (b, s)
                or (extra_tokens.shape[-1] != c.width)
            ):
                raise ValueError(
                    f"extra_tokens must be (B={b}, S={s}, E, {c.width}), "
                    f"got {tuple(extra_tokens.shape)}"
                )
            n_extra = extra_tokens.shape[2]
            x = jnp.concatenate([x[:, :, :1], extra_tokens.astype(x.dtype), x[:, :, 1:]], axis=2)
        n_tok = x.shape[2]
        token_steps = None
        if causal_global:
            if step_ids is None:
                raise ValueError("deep(causal_global=True) needs step_ids (S,) or (B, S)")
            steps = jnp.asarray(step_ids)
            if steps.shape not in ((s,), (b, s)):
                raise ValueError(f"step_ids must be ({s},) or ({b}, {s}), got {steps.shape}")
            token_steps = jnp.repeat(steps, n_tok, axis=-1)
        key_valid = None
        if slot_valid is not None:
            if slot_valid.shape != (b, s):
                raise ValueError(f"slot_valid must be ({b}, {s}), got {slot_valid.shape}")
            key_valid = jnp.repeat(slot_valid.astype(bool), n_tok, axis=-1)[:, None, None, :]
        cam = None
        if split < c.alt_start:
            cam = self.camera_tokens(params, b, s, ref_slot)
        x, feats, cams, layers = self._run(
            params,
            x,
            start=split + 1,
            stop=c.depth,
            grid_hw=grid,
            n_extra=n_extra,
            cam=cam,
            token_steps=token_steps,
            key_valid=key_valid,
            collect=True,
        )
        return DeepOutput(
            tokens=x,
            normed=self._final_norm(params, x),
            features=feats,
            camera_tokens=cams,
            feature_layers=layers,
            n_extra=n_extra,
        )

    @staticmethod
    def _square_grid(n_patches: int) -> tuple[int, int]:
        g = int(round(n_patches**0.5))
        if g * g != n_patches:
            raise ValueError(
                f"{n_patches} patch tokens are not a square grid; pass image_hw=(H, W)"
            )
        return g, g

    def depth_head(
        self,
        params: dict,
        features: Sequence[jax.Array],
        image_hw: tuple[int, int],
        *,
        return_ray: bool = False,
    ):
        """The DualDPT head, in ``head_dtype`` (float32 by default).

        Args:
          features: the 4 out-layer features, each (B, S, P, 2D).
          image_hw: (H, W) of the images, multiples of 14 with P = (H/14)(W/14).
          return_ray: also return the auxiliary ray branch.

        Returns:
          (depth (B, S, H, W), confidence (B, S, H, W)) float32, plus with return_ray
          ray (B, S, 8 H/14, 8 W/14, 6) and ray confidence (B, S, 8 H/14, 8 W/14).
        """
        c = self.config
        if len(features) != 4:
            raise ValueError(
                f"depth_head needs the 4 out-layer features, got {len(features)}; a split "
                f"at or after out layer {c.out_layers[0]} leaves fewer"
            )
        grid = self._grid(image_hw)
        b, s, p, ch = features[0].shape
        if p != grid[0] * grid[1] or ch != 2 * c.width:
            raise ValueError(
                f"features must be (B, S, {grid[0] * grid[1]}, {2 * c.width}) for image "
                f"{tuple(image_hw)}, got {tuple(features[0].shape)}"
            )
        flat = [f.reshape(b * s, p, ch).astype(_dt(c.head_dtype)) for f in features]
        out = self._head.apply({"params": params["head"]}, flat, grid, tuple(image_hw))
        out = {k: v.reshape(b, s, *v.shape[1:]) for k, v in out.items()}
        if return_ray:
            return out["depth"], out["depth_conf"], out["ray"], out["ray_conf"]
        return out["depth"], out["depth_conf"]

    def backbone(
        self, params: dict, images: jax.Array, *, ref_view_strategy: str | None = None
    ) -> tuple[DeepOutput, jax.Array]:
        """The full backbone on (B, V, H, W, 3) images, without the head.

        With V >= 3 the reference view is chosen by ``ref_view_strategy`` (default: the
        config's, ``saddle_balanced`` like the package); with fewer views it is view 0.

        Returns:
          (:class:`DeepOutput` over the V views, ref_view int32 (B,)).
        """
        c = self.config
        strategy = c.ref_view_strategy if ref_view_strategy is None else ref_view_strategy
        x = self.embed(params, images)
        b, v = x.shape[:2]
        grid = self._grid(images.shape[2:4])
        ref = jnp.zeros((b,), jnp.int32)
        # The package selects from the cls tokens entering block alt_start - 1.
        x = self._run(params, x, start=0, stop=c.alt_start - 1, grid_hw=grid)[0]
        if v >= REF_SELECTION_MIN_VIEWS:
            ref = select_reference_view(x[:, :, 0], strategy)
        out = self.deep(
            params, x, split_layer=c.alt_start - 2, image_hw=images.shape[2:4], ref_slot=ref
        )
        return out, ref

    def forward(
        self, params: dict, images: jax.Array, *, ref_view_strategy: str | None = None
    ) -> DA3Output:
        """The full DA3 network (:meth:`backbone` then :meth:`depth_head`)."""
        deep, ref = self.backbone(params, images, ref_view_strategy=ref_view_strategy)
        depth, conf, ray, ray_conf = self.depth_head(
            params, deep.features, images.shape[2:4], return_ray=True
        )
        return DA3Output(
            depth=depth,
            depth_conf=conf,
            ray=ray,
            ray_conf=ray_conf,
            features=deep.features,
            camera_tokens=deep.camera_tokens,
            ref_view=ref,
        )


def init(config: DA3Config, rng: jax.Array) -> dict:
    """Random DA3 params for ``config``: ``{"backbone": ..., "head": ...}``."""
    return DA3(config).init(rng)
