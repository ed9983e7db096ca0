"""DA3's DualDPT depth head in PyTorch (NCHW), as gam_jax computes it.

Per level: LayerNorm, 1x1 projection, UV position embedding, resize to strides (x4, x2,
x1, /2) of the patch grid; RefineNet fusion; bilinear upsampling (align_corners=True)
to the image; ``depth = exp``, ``conf = exp + 1``. The auxiliary ray branch's parameters
are held (the file carries them, so the state dict loads strictly) but never evaluated:
GAM reads depth only. Its LayerNorm is shared by the four levels in DA3 and stored once,
under level 0 (``scratch.output_conv2_aux.0.2``), as in the hub file.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

AUX_LEVELS = 4
HEAD_FEATURES_2 = 32
POS_EMBED_RATIO = 0.1
UV_OMEGA0 = 100.0
LN_EPS = 1e-5


def uv_embedding(h: int, w: int, channels: int, aspect: float) -> np.ndarray:
    """The head's UV position embedding (times 0.1) for an (h, w) map: (channels, h, w).

    ``create_uv_grid`` (span normalised by the image diagonal, pixel centres), then
    sin/cos of u in the first half of the channels and of v in the second.
    """
    diag = (aspect**2 + 1.0) ** 0.5
    span_x, span_y = aspect / diag, 1.0 / diag
    xs = np.linspace(-span_x * (w - 1) / w, span_x * (w - 1) / w, w, dtype=np.float32)
    ys = np.linspace(-span_y * (h - 1) / h, span_y * (h - 1) / h, h, dtype=np.float32)
    uu, vv = np.meshgrid(xs, ys, indexing="xy")  # (h, w)

    def sincos(dim: int, pos: np.ndarray) -> np.ndarray:
        omega = np.arange(dim // 2, dtype=np.float32) / np.float32(dim / 2.0)
        omega = (1.0 / UV_OMEGA0**omega).astype(np.float32)
        out = pos.reshape(-1)[:, None] * omega[None, :]
        return np.concatenate([np.sin(out), np.cos(out)], axis=1)

    emb = np.concatenate([sincos(channels // 2, uu), sincos(channels // 2, vv)], axis=1)
    emb = (emb.reshape(h, w, channels) * np.float32(POS_EMBED_RATIO)).astype(np.float32)
    return np.ascontiguousarray(emb.transpose(2, 0, 1))


def _add_uv(x: torch.Tensor, aspect: float) -> torch.Tensor:
    _, c, h, w = x.shape
    pe = torch.from_numpy(uv_embedding(h, w, c, aspect)).to(x.device, x.dtype)
    return x + pe


def _conv(cin: int, cout: int, k: int, stride: int = 1, bias: bool = True) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, k, stride=stride, padding=(k - 1) // 2, bias=bias)


def resize_bilinear(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=True)


class ResidualConvUnit(nn.Module):
    def __init__(self, f: int):
        super().__init__()
        self.conv1 = _conv(f, f, 3)
        self.conv2 = _conv(f, f, 3)

    def forward(self, x):
        return self.conv2(F.relu(self.conv1(F.relu(x)))) + x


class FusionBlock(nn.Module):
    """(+ resConfUnit1(skip)) -> resConfUnit2 -> bilinear upsample -> 1x1 out_conv."""

    def __init__(self, f: int, has_residual: bool = True):
        super().__init__()
        if has_residual:
            self.resConfUnit1 = ResidualConvUnit(f)
        self.resConfUnit2 = ResidualConvUnit(f)
        self.out_conv = _conv(f, f, 1)

    def forward(self, x, skip=None, size=None):
        if skip is not None and hasattr(self, "resConfUnit1"):
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        size = (x.shape[-2] * 2, x.shape[-1] * 2) if size is None else size
        return self.out_conv(resize_bilinear(x, size))


class _AuxOut(nn.Module):
    """Ray output conv of one level: children ``0`` (3x3) and ``5`` (1x1) as in DA3;
    level 0 also holds the shared LayerNorm as child ``2``."""

    def __init__(self, f: int, with_norm: bool):
        super().__init__()
        self.add_module("0", _conv(f // 2, HEAD_FEATURES_2, 3))
        if with_norm:
            self.add_module("2", nn.LayerNorm(HEAD_FEATURES_2, eps=LN_EPS))
        self.add_module("5", _conv(HEAD_FEATURES_2, 7, 1))


class Scratch(nn.Module):
    def __init__(self, features: int, out_channels):
        super().__init__()
        f = features
        for k, c in enumerate(out_channels):
            self.add_module(f"layer{k + 1}_rn", _conv(c, f, 3, bias=False))
        for suffix in ("", "_aux"):
            for k in range(1, 5):
                self.add_module(f"refinenet{k}{suffix}", FusionBlock(f, has_residual=k < 4))
        self.output_conv1 = _conv(f, f // 2, 3)
        self.output_conv2 = nn.Sequential(
            _conv(f // 2, HEAD_FEATURES_2, 3), nn.ReLU(), _conv(HEAD_FEATURES_2, 2, 1)
        )
        self.output_conv1_aux = nn.ModuleList(
            nn.Sequential(*[_conv(f if j % 2 == 0 else f // 2, f // 2 if j % 2 == 0 else f, 3)
                            for j in range(5)])
            for _ in range(AUX_LEVELS)
        )  # fmt: skip
        self.output_conv2_aux = nn.ModuleList(_AuxOut(f, lvl == 0) for lvl in range(AUX_LEVELS))


class DualDPT(nn.Module):
    """The DA3 head; parameter names as the DA3 package's ``head.*``."""

    def __init__(self, dim_in: int, features: int, out_channels, patch_size: int = 14):
        super().__init__()
        oc = tuple(out_channels)
        self.patch_size = patch_size
        self.norm = nn.LayerNorm(dim_in, eps=LN_EPS)
        self.projects = nn.ModuleList(nn.Conv2d(dim_in, c, 1) for c in oc)
        self.resize_layers = nn.ModuleList(
            [
                nn.ConvTranspose2d(oc[0], oc[0], 4, stride=4),
                nn.ConvTranspose2d(oc[1], oc[1], 2, stride=2),
                nn.Identity(),
                _conv(oc[3], oc[3], 3, stride=2),
            ]
        )
        self.scratch = Scratch(features, oc)

    def forward(self, feats, grid_hw: tuple[int, int], image_hw: tuple[int, int]):
        """feats: 4 x (N, gh * gw, dim_in) patch tokens -> depth, conf (N, gh*p, gw*p) f32."""
        gh, gw = grid_hw
        aspect = image_hw[1] / image_hw[0]
        s = self.scratch
        rn = []
        for k, x in enumerate(feats):
            x = self.norm(x).transpose(1, 2).reshape(x.shape[0], -1, gh, gw)
            x = _add_uv(self.projects[k](x), aspect)
            x = self.resize_layers[k](x)
            rn.append(getattr(s, f"layer{k + 1}_rn")(x))
        size = lambda a: tuple(a.shape[-2:])
        out = s.refinenet4(rn[3], size=size(rn[2]))
        out = s.refinenet3(out, rn[2], size=size(rn[1]))
        out = s.refinenet2(out, rn[1], size=size(rn[0]))
        out = s.refinenet1(out, rn[0])
        main = s.output_conv1(out)
        main = resize_bilinear(main, (gh * self.patch_size, gw * self.patch_size))
        logits = s.output_conv2(_add_uv(main, aspect)).float()
        return torch.exp(logits[:, 0]), torch.exp(logits[:, 1]) + 1.0
