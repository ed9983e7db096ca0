"""The DA3 network in PyTorch, split for GAM: shallow encoder, deep decoder, depth head.

Parameter names are the DA3 package's (``backbone.pretrained.blocks.3.attn.qkv.weight``,
``head.scratch.refinenet1.out_conv.weight``, ...). The details that make DA3 what it is:

* patch 14 embedding, cls token, a learned 37 x 37 position embedding resized bicubically
  (DINOv2's ``scale_factor = (n + 0.1) / 37``, no resize for a square 37 x 37 grid);
* blocks before ``alt_start`` attend within an image, without QK-norm or RoPE; from
  ``alt_start`` on, even blocks attend within a slot and odd blocks across all slots, with
  per-head QK LayerNorm and 2-D RoPE (base 100; first half of each head rotated by the
  row, second half by the column; local positions (y + 1, x + 1) for patches, global
  positions (1, 1); special tokens (0, 0));
* token 0 of every slot becomes a learned camera token just before block ``alt_start``
  (entry 0 for the reference slot, entry 1 elsewhere);
* head features at the out layers: ``concat(local stream, LN(current stream))`` of the
  patch tokens.

GAM inserts its action token after token 0 in the deep blocks (RoPE position (0, 0)) and
may make the global blocks step-causal.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import DA3Spec
from .dpt import DualDPT
from .layers import LayerScale, attention, rotate_half

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
BLOCK_LN_EPS = 1e-6
LN_EPS = 1e-5
POS_OFFSET = 0.1  # DINOv2's interpolate_offset


def _rope_1d(x: torch.Tensor, pos: torch.Tensor, base: float) -> torch.Tensor:
    dim = x.shape[-1]
    inv = 1.0 / (base ** (torch.arange(0, dim, 2, dtype=torch.float32, device=x.device) / dim))
    ang = pos.float()[:, None] * inv[None, :]
    ang = torch.cat([ang, ang], dim=-1)[:, None, :]  # (T, 1, dim) over (..., T, heads, dim)
    xf = x.float()
    return (xf * ang.cos() + rotate_half(xf) * ang.sin()).to(x.dtype)


def rope_2d(x: torch.Tensor, pos: torch.Tensor, base: float) -> torch.Tensor:
    """x (..., T, heads, hd), pos int (T, 2) as (y, x) -> x rotated."""
    half = x.shape[-1] // 2
    return torch.cat(
        [_rope_1d(x[..., :half], pos[:, 0], base), _rope_1d(x[..., half:], pos[:, 1], base)], -1
    )


def local_positions(gh: int, gw: int, n_special: int, device) -> torch.Tensor:
    """(n_special + gh gw, 2): special tokens (0, 0), patch (r, c) at (r + 1, c + 1)."""
    yy, xx = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    patch = torch.stack([yy.reshape(-1), xx.reshape(-1)], -1) + 1
    return torch.cat([torch.zeros(n_special, 2, dtype=torch.long), patch]).to(device)


def global_positions(gh: int, gw: int, n_special: int, device) -> torch.Tensor:
    """(n_special + gh gw, 2): special tokens (0, 0), every patch (1, 1)."""
    pos = torch.ones(n_special + gh * gw, 2, dtype=torch.long)
    pos[:n_special] = 0
    return pos.to(device)


class Attention(nn.Module):
    def __init__(self, width: int, heads: int, qk_norm: bool, rope_freq: float | None):
        super().__init__()
        self.heads = heads
        self.rope_freq = rope_freq
        self.qkv = nn.Linear(width, 3 * width)
        if qk_norm:
            self.q_norm = nn.LayerNorm(width // heads, eps=LN_EPS)
            self.k_norm = nn.LayerNorm(width // heads, eps=LN_EPS)
        self.proj = nn.Linear(width, width)

    def forward(self, x, pos=None, mask=None):
        b, t, d = x.shape
        qkv = self.qkv(x).reshape(b, t, 3, self.heads, d // self.heads)
        q, k, v = qkv.unbind(2)
        if hasattr(self, "q_norm"):
            q, k = self.q_norm(q), self.k_norm(k)
        if self.rope_freq is not None and pos is not None:
            q, k = rope_2d(q, pos, self.rope_freq), rope_2d(k, pos, self.rope_freq)
        return self.proj(attention(q, k, v, mask).reshape(b, t, d))


class Mlp(nn.Module):
    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(width, hidden)
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))  # exact (erf) GELU


class SwiGLU(nn.Module):
    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.w12 = nn.Linear(width, 2 * hidden)
        self.w3 = nn.Linear(hidden, width)

    def forward(self, x):
        x1, x2 = self.w12(x).chunk(2, dim=-1)
        return self.w3(F.silu(x1) * x2)


class Block(nn.Module):
    def __init__(self, spec: DA3Spec, index: int):
        super().__init__()
        w = spec.width
        late = index >= spec.alt_start
        self.norm1 = nn.LayerNorm(w, eps=BLOCK_LN_EPS)
        self.attn = Attention(w, spec.heads, late, spec.rope_freq if late else None)
        self.ls1 = LayerScale(w)
        self.norm2 = nn.LayerNorm(w, eps=BLOCK_LN_EPS)
        self.mlp = (Mlp if spec.ffn == "mlp" else SwiGLU)(w, spec.ffn_hidden)
        self.ls2 = LayerScale(w)

    def forward(self, x, pos=None, mask=None):
        x = x + self.ls1(self.attn(self.norm1(x), pos, mask))
        return x + self.ls2(self.mlp(self.norm2(x)))


class PatchEmbed(nn.Module):
    def __init__(self, width: int, patch: int):
        super().__init__()
        self.proj = nn.Conv2d(3, width, patch, stride=patch)

    def forward(self, x):  # (N, 3, H, W) -> (N, P, D), patches row-major
        return self.proj(x).flatten(2).transpose(1, 2)


class ViT(nn.Module):
    """``backbone.pretrained``: DinoV2 with alternating attention and camera tokens."""

    def __init__(self, spec: DA3Spec):
        super().__init__()
        d = spec.width
        self.spec = spec
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.camera_token = nn.Parameter(torch.zeros(1, 2, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + spec.pos_grid**2, d))
        self.patch_embed = PatchEmbed(d, spec.patch_size)
        self.blocks = nn.ModuleList(Block(spec, i) for i in range(spec.depth))
        self.norm = nn.LayerNorm(d, eps=LN_EPS)


class _Backbone(nn.Module):
    def __init__(self, spec: DA3Spec):
        super().__init__()
        self.pretrained = ViT(spec)


class DA3(nn.Module):
    """The DA3 network as GAM uses it (state dict: ``backbone.*``, ``head.*``)."""

    def __init__(self, spec: DA3Spec):
        super().__init__()
        self.spec = spec
        self.backbone = _Backbone(spec)
        self.head = DualDPT(2 * spec.width, spec.head_features, spec.head_out_channels)

    @property
    def vit(self) -> ViT:
        return self.backbone.pretrained

    def _grid(self, image_hw) -> tuple[int, int]:
        p = self.spec.patch_size
        h, w = image_hw
        if h % p or w % p:
            raise ValueError(f"image size {(h, w)} is not a multiple of the patch size {p}")
        return h // p, w // p

    def _pos_embed(self, gh: int, gw: int) -> torch.Tensor:
        table = self.vit.pos_embed.float()
        g = self.spec.pos_grid
        if gh * gw == g * g and gh == gw:
            return table
        patch = table[:, 1:].reshape(1, g, g, -1).permute(0, 3, 1, 2)
        patch = F.interpolate(
            patch,
            scale_factor=((gh + POS_OFFSET) / g, (gw + POS_OFFSET) / g),
            mode="bicubic",
            antialias=False,
        )
        if tuple(patch.shape[-2:]) != (gh, gw):
            raise ValueError(f"position-embedding resize {g} -> ({gh}, {gw}) is inexact")
        patch = patch.permute(0, 2, 3, 1).reshape(1, gh * gw, -1)
        return torch.cat([table[:, :1], patch], dim=1)

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """(B, V, H, W, 3) uint8 (or float in [0, 1]) -> (B, V, 1 + P, D)."""
        b, v, h, w, _ = images.shape
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        mean = torch.tensor(IMAGENET_MEAN, device=x.device)
        std = torch.tensor(IMAGENET_STD, device=x.device)
        x = ((x - mean) / std).reshape(b * v, h, w, 3).permute(0, 3, 1, 2)
        dt = self.vit.cls_token.dtype
        tok = self.vit.patch_embed(x.to(dt))
        cls = self.vit.cls_token.expand(b * v, 1, -1).to(tok.dtype)
        tok = torch.cat([cls, tok], dim=1) + self._pos_embed(*self._grid((h, w))).to(tok.dtype)
        return tok.reshape(b, v, -1, self.spec.width)

    def camera_tokens(self, batch: int, slots: int, ref_slot: torch.Tensor | None):
        """(B, S, D): entry 0 of the camera token on each reference slot, entry 1 elsewhere."""
        cam = self.vit.camera_token[0]
        dev = cam.device
        ref = torch.zeros(batch, dtype=torch.long, device=dev) if ref_slot is None else ref_slot
        is_ref = torch.arange(slots, device=dev)[None, :] == ref.to(dev)[:, None]
        return torch.where(is_ref[..., None], cam[0], cam[1])

    def run(
        self,
        x: torch.Tensor,
        start: int,
        stop: int,
        grid_hw: tuple[int, int],
        *,
        n_extra: int = 0,
        cam: torch.Tensor | None = None,
        token_steps: torch.Tensor | None = None,
        key_valid: torch.Tensor | None = None,
        collect: bool = False,
    ):
        """Blocks ``start .. stop - 1`` on slot tokens x (B, S, N, D), N = 1 + E + P.

        ``cam`` (B, S, D) overwrites token 0 before block alt_start; global blocks mask
        keys by ``key_valid`` (B, S N) and, with ``token_steps`` (B, S N), keys at later
        steps. Returns (x, out-layer features, out-layer camera tokens).
        """
        spec = self.spec
        b, s, n, d = x.shape
        n_special = 1 + n_extra
        dev = x.device
        lpos = local_positions(*grid_hw, n_special, dev)
        gpos = global_positions(*grid_hw, n_special, dev).repeat(s, 1)
        mask = None
        if key_valid is not None:
            mask = key_valid[:, None, None, :]
        if token_steps is not None:
            causal = token_steps[:, None, None, :] <= token_steps[:, None, :, None]
            mask = causal if mask is None else mask & causal
        local = x
        feats, cams = [], []
        for i in range(start, stop):
            if i == spec.alt_start and cam is not None:
                x = x.clone()
                x[:, :, 0] = cam.to(x.dtype)
                local = x
            blk = self.vit.blocks[i]
            rope = i >= spec.alt_start
            if spec.is_global(i):
                y = blk(x.reshape(b, s * n, d), gpos if rope else None, mask)
                x = y.reshape(b, s, n, d)
            else:
                x = blk(x.reshape(b * s, n, d), lpos if rope else None).reshape(b, s, n, d)
                local = x
            if collect and i in spec.out_layers:
                normed = self.vit.norm(x[:, :, n_special:])
                feats.append(torch.cat([local[:, :, n_special:], normed], dim=-1))
                cams.append(torch.cat([local[:, :, 0], x[:, :, 0]], dim=-1))
        return x, feats, cams

    def shallow(self, images: torch.Tensor) -> torch.Tensor:
        """GAM's frozen encoder: embed + blocks 0 .. L_s. (B, V, H, W, 3) -> (B, V, N, D)."""
        split = self.spec.split_layer
        x = self.embed(images)
        cam = None
        if split >= self.spec.alt_start:  # the camera token is written inside the shallow part
            cam = self.camera_tokens(x.shape[0], x.shape[1], None)
        grid = self._grid(images.shape[2:4])
        return self.run(x, 0, split + 1, grid, cam=cam)[0]

    def deep(
        self,
        tokens: torch.Tensor,
        extra_tokens: torch.Tensor,
        image_hw: tuple[int, int],
        *,
        step_ids: torch.Tensor | None = None,
        slot_valid: torch.Tensor | None = None,
        ref_slot: torch.Tensor | None = None,
    ):
        """GAM's deep decoder: blocks L_s + 1 .. depth - 1 over S slots.

        Args:
          tokens: (B, S, 1 + P, D) split tokens per slot.
          extra_tokens: (B, S, E, D), inserted after token 0.
          step_ids: optional int (S,) step of each slot: global blocks become step-causal.
          slot_valid: optional bool (B, S); False slots are masked out as keys.
          ref_slot: optional int (B,) slot given the reference camera token (default 0).

        Returns:
          (final-normed tokens (B, S, 1 + E + P, D), 4 head features (B, S, P, 2D)).
        """
        b, s, _, d = tokens.shape
        e = extra_tokens.shape[2]
        dt = self.vit.cls_token.dtype
        tokens, extra_tokens = tokens.to(dt), extra_tokens.to(dt)
        x = torch.cat([tokens[:, :, :1], extra_tokens, tokens[:, :, 1:]], dim=2)
        n_tok = x.shape[2]
        token_steps = None
        if step_ids is not None:
            token_steps = step_ids.repeat_interleave(n_tok).expand(b, -1)
        key_valid = None
        if slot_valid is not None:
            key_valid = slot_valid.bool().repeat_interleave(n_tok, dim=1)
        cam = None
        if self.spec.split_layer < self.spec.alt_start:
            cam = self.camera_tokens(b, s, ref_slot)
        x, feats, _ = self.run(
            x,
            self.spec.split_layer + 1,
            self.spec.depth,
            self._grid(image_hw),
            n_extra=e,
            cam=cam,
            token_steps=token_steps,
            key_valid=key_valid,
            collect=True,
        )
        return self.vit.norm(x), feats

    def depth_head(self, features, image_hw: tuple[int, int]):
        """4 x (B, S, P, 2D) -> depth, confidence (B, S, H, W) float32."""
        b, s, p, c = features[0].shape
        flat = [f.reshape(b * s, p, c).to(self.head.norm.weight.dtype) for f in features]
        depth, conf = self.head(flat, self._grid(image_hw), tuple(image_hw))
        return depth.reshape(b, s, *depth.shape[1:]), conf.reshape(b, s, *conf.shape[1:])
