"""The numpy twin of :mod:`gam_jax.data.augment` (frame decoding, crop, resize, the
paper's augmentation), for the Grain backend: no TensorFlow.

What is already written over an array namespace in ``augment`` runs here on numpy
through :data:`NP`: the rotation taps, the colour jitter, the uint8 rounding and the
depth threshold. What ``augment`` does with TensorFlow kernels has a twin here:

* JPEG decoding with simplejpeg (libjpeg-turbo) in ``tf.io.decode_jpeg``'s default
  mode: the fast integer IDCT and fancy upsampling, which give the same pixels (Pillow
  decodes with the accurate IDCT: up to 12 grey levels apart on 80% of the pixels of a
  bridge frame); PNG with Pillow (lossless); the structural checks of
  :func:`augment.frame_status`;
* ``ResizeBicubic`` with half-pixel centres (TensorFlow's kernel: Keys a = -0.5 from a
  1024-entry table, taps outside the frame dropped and the rest renormalised) and
  ``tf.image.resize(bilinear)``, both as separable 4- and 2-tap gathers;
* the crop box (float32 arithmetic, round half to even), the intrinsics update.

Random draws come from a ``numpy.random.Generator`` per sample (Grain's
``random_map``): the same distributions as the TensorFlow path, not the same numbers,
so augmented samples match in statistics, and un-augmented ones (evaluation, or
:meth:`AugmentConfig.none`) match the tf.data path array for array
(``tests/data/test_grain_parity.py``).
"""

from __future__ import annotations

import functools
import io
import math

import numpy as np

from gam_jax.data import augment as A
from gam_jax.data.augment import EXTERNAL, AugmentConfig

V = 2
_JPEG_SOI, _JPEG_EOI = b"\xff\xd8\xff", b"\xff\xd9"
_PNG_SIG, _PNG_END = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


class _Numpy:
    """numpy under the names :func:`augment.color_jitter` / ``rotation_taps`` use."""

    def __getattr__(self, name):
        return getattr(np, name)

    @staticmethod
    def astype(x, dtype):
        return np.asarray(x).astype(dtype)

    @staticmethod
    def arange(n, dtype):
        return np.arange(n, dtype=dtype)

    @staticmethod
    def mean_grey(x):
        return np.mean(A._grey(x), axis=(1, 2, 3), keepdims=True, dtype=np.float32)


NP = _Numpy()


# --- checks and decoding -------------------------------------------------------------


def is_jpeg(s: bytes) -> bool:
    """SOI at the start, EOI ending within the last 16 bytes (as ``augment.is_jpeg``)."""
    return s.startswith(_JPEG_SOI) and _JPEG_EOI in s[max(0, len(s) - len(_JPEG_EOI) - 15) :]


def is_png(s: bytes) -> bool:
    return s.startswith(_PNG_SIG) and _PNG_END in s[max(0, len(s) - len(_PNG_END)) :]


def frame_status(s: bytes) -> tuple[bool, bool]:
    """(present, decodable) of an encoded frame; ``b""`` is absent."""
    present = len(s) > 0
    return present, present and (is_jpeg(s) or is_png(s))


def decode_rgb(s: bytes) -> np.ndarray:
    """JPEG/PNG bytes -> (h, w, 3) uint8, the pixels ``augment.decode_rgb`` gives."""
    if is_png(s):
        from PIL import Image

        with Image.open(io.BytesIO(s)) as im:
            return np.asarray(im.convert("RGB"))
    import simplejpeg

    # tf.io.decode_jpeg's defaults: dct_method "" is libjpeg's fast integer IDCT.
    return simplejpeg.decode_jpeg(s, colorspace="RGB", fastdct=True, fastupsample=False)


def decode_depth_mm(s: bytes) -> np.ndarray:
    """uint16 PNG -> (h, w) its values, millimetres (0 = invalid)."""
    from PIL import Image

    with Image.open(io.BytesIO(s)) as im:
        mm = np.asarray(im)
    return mm[..., 0] if mm.ndim == 3 else mm


def mm_to_metres(mm):
    """Millimetres (any integer array, numpy or jax) -> float32 metres, the one rounding
    both the host and the device backend use."""
    return mm.astype(np.float32) / np.float32(1000.0)


def decode_depth(s: bytes) -> np.ndarray:
    """uint16 PNG in millimetres -> (h, w) float32 metres (0 = invalid)."""
    return mm_to_metres(decode_depth_mm(s))


def jpeg_round_trip(img: np.ndarray, quality: int) -> np.ndarray:
    """(h, w, 3) uint8 through JPEG at ``quality`` (4:2:0, as adjust_jpeg_quality)."""
    import simplejpeg

    enc = simplejpeg.encode_jpeg(np.ascontiguousarray(img), quality=quality, colorsubsampling="420")
    return decode_rgb(enc)


# --- geometry --------------------------------------------------------------------------


def crop_box(h, w, side, top_u, left_u, centre: bool):
    """(top, left, ch, cw) int crop windows of (h, w) frames; arrays or scalars, float32
    arithmetic and half-to-even rounding as ``augment.crop_box``."""
    h, w = np.asarray(h, np.int64), np.asarray(w, np.int64)
    side = np.float32(side) if np.isscalar(side) else np.asarray(side, np.float32)
    ch = np.maximum(1, np.round(h.astype(np.float32) * side).astype(np.int64))
    cw = np.maximum(1, np.round(w.astype(np.float32) * side).astype(np.int64))
    if centre:
        return (h - ch) // 2, (w - cw) // 2, ch, cw
    top = np.floor(np.float32(top_u) * (h - ch + 1).astype(np.float32)).astype(np.int64)
    left = np.floor(np.float32(left_u) * (w - cw + 1).astype(np.float32)).astype(np.int64)
    return np.minimum(top, h - ch), np.minimum(left, w - cw), ch, cw


@functools.cache
def _cubic_table(a: float = -0.5, n: int = 1024) -> np.ndarray:
    """TensorFlow's bicubic coefficient table: (n + 1, 2) [near(x), far(x + 1)]."""
    x = np.arange(n + 1, dtype=np.float32) / np.float32(n)
    near = ((a + 2) * x - (a + 3)) * x * x + 1
    y = x + 1
    far = ((a * y - 5 * a) * y + 8 * a) * y - 4 * a
    return np.stack([near, far], -1).astype(np.float32)


@functools.cache
def bicubic_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """(n_out, 4) source indices and float32 weights of TensorFlow's half-pixel
    ``ResizeBicubic`` (taps outside the frame weigh 0, the rest are renormalised)."""
    table, n = _cubic_table(), 1024
    scale = np.float32(n_in / n_out)
    idx = np.zeros((n_out, 4), np.int64)
    wts = np.zeros((n_out, 4), np.float32)
    for o in range(n_out):
        src = (np.float32(o) + np.float32(0.5)) * scale - np.float32(0.5)
        base = int(math.floor(src))
        off = int(np.rint(np.float32(src - base) * n))
        w = np.array(
            [table[off, 1], table[off, 0], table[n - off, 0], table[n - off, 1]], np.float32
        )
        i = base + np.arange(-1, 3)
        inside = (i >= 0) & (i < n_in)
        w = np.where(inside, w, np.float32(0))
        total = w.sum(dtype=np.float32)
        if abs(total) >= 1000.0 * np.finfo(np.float32).tiny:
            w = w * (np.float32(1) / total)
        idx[o], wts[o] = np.clip(i, 0, n_in - 1), w
    return idx, wts


@functools.cache
def bilinear_taps(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """(n_out, 2) source indices and weights of ``tf.image.resize(method="bilinear")``."""
    scale = np.float32(n_in / n_out)
    idx = np.zeros((n_out, 2), np.int64)
    wts = np.zeros((n_out, 2), np.float32)
    for o in range(n_out):
        src = (np.float32(o) + np.float32(0.5)) * scale - np.float32(0.5)
        f = math.floor(src)
        lerp = np.float32(src - f)
        idx[o] = max(f, 0), min(math.ceil(src), n_in - 1)
        wts[o] = np.float32(1) - lerp, lerp
    return idx, wts


def _taps0(x: np.ndarray, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Resamples axis 0 of ``x`` (n, m, c), any dtype -> float32:
    ``out[o] = sum_k x[idx[o, k]] w[o, k]``, summed in tap order as TensorFlow's kernels do.

    Gathers of whole rows instead of a weight-matrix product: no BLAS call (whose threads
    contend with Grain's reader threads). Into three buffers reused across the taps:
    fresh frame-sized arrays cost a page fault per 4 KiB, which was half the time.
    """
    shape = (idx.shape[0], *x.shape[1:])
    g = np.empty(shape, x.dtype)
    out = np.empty(shape, np.float32)
    tmp = np.empty(shape, np.float32)
    np.take(x, idx[:, 0], axis=0, out=g, mode="clip")  # in range; "raise" buffers out
    np.multiply(g, w[:, 0, None, None], out=out)
    for k in range(1, idx.shape[1]):
        np.take(x, idx[:, k], axis=0, out=g, mode="clip")
        np.multiply(g, w[:, k, None, None], out=tmp)
        out += tmp
    return out


def _separable(img: np.ndarray, size: int, taps) -> np.ndarray:
    """(h, w, c) -> (S, S, c) float32: rows, then columns (as rows of the transpose)."""
    h, w = img.shape[:2]
    x = _taps0(img, *taps(h, size))
    x = _taps0(np.ascontiguousarray(x.transpose(1, 0, 2)), *taps(w, size))
    return x.transpose(1, 0, 2)


def resize_bicubic(img: np.ndarray, size: int) -> np.ndarray:
    """(h, w, c) -> (S, S, c) float32, TensorFlow's half-pixel bicubic kernel."""
    return _separable(img, size, bicubic_taps)


def resize_bilinear(img: np.ndarray, size: int) -> np.ndarray:
    """(h, w, c) -> (S, S, c) float32, half-pixel bilinear (``tf.image.resize``).

    At the same size every weight is (1, 0): the frame itself, without the work.
    """
    if img.shape[0] == size and img.shape[1] == size:
        return img.astype(np.float32)
    return _separable(img, size, bilinear_taps)


def rotation_affine(size: int, angle_deg: np.ndarray) -> np.ndarray:
    """(N, 3, 3) forward pixel affine of rotating by ``angle_deg`` (N,) (augment's)."""
    th = np.asarray(angle_deg, np.float32) * np.float32(math.pi / 180.0)
    a, b = np.cos(th), np.sin(th)
    c = np.float32((size - 1) * 0.5)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack(
        [
            np.stack([a, b, (1 - a) * c - b * c], -1),
            np.stack([-b, a, b * c + (1 - a) * c], -1),
            np.stack([z, z, o], -1),
        ],
        -2,
    ).astype(np.float32)


def rotate(x: np.ndarray, angle_deg: float, scale: float = 1.0) -> np.ndarray:
    """(n, S, S, ch) rotated about the centre, bilinear, zeros outside -> float32.

    ``x`` may be uint8: each tap is gathered as bytes and converted after (a quarter of
    the memory traffic), ``x / scale`` exactly as if it had been converted first. The
    frames are laid out pixel-major, (S * S, n * ch), so one gather moves every frame's
    and channel's value of a source pixel at once.
    """
    n, size, ch = x.shape[0], x.shape[1], x.shape[-1]
    flat = np.ascontiguousarray(x.reshape(n, size * size, ch).transpose(1, 0, 2))
    flat = flat.reshape(size * size, n * ch)
    g = np.empty_like(flat)
    out = np.zeros(flat.shape, np.float32)
    tmp = np.empty(flat.shape, np.float32)
    for row, col, w in A.rotation_taps(size, np.float32(angle_deg), NP):
        np.take(flat, (row * size + col).reshape(-1), axis=0, out=g, mode="clip")
        tmp[...] = g
        if scale != 1.0:
            tmp /= np.float32(scale)
        tmp *= w.reshape(-1, 1)
        out += tmp
    return out.reshape(size * size, n, ch).transpose(1, 0, 2).reshape(x.shape)


# --- per frame ---------------------------------------------------------------------------


def prepare_rgb(s: bytes, ok: bool, p: tuple, cfg: AugmentConfig, train: bool):
    """One encoded frame -> ((S, S, 3) uint8, (h, w) source size); zeros if not ``ok``.
    ``p`` is (side, top_u, left_u, centre)."""
    size = cfg.image_size
    if not ok:
        return np.zeros((size, size, 3), np.uint8), (0, 0)
    img = decode_rgb(s)
    h, w = img.shape[:2]
    quality = cfg.jpeg_quality if (train or cfg.eval_jpeg) else 0
    if 0 < quality < 100 and (is_png(s) or cfg.jpeg_reencode_jpeg):
        img = jpeg_round_trip(img, quality)
    top, left, ch, cw = (int(v) for v in crop_box(h, w, *p))
    img = img[top : top + ch, left : left + cw]
    if ch != size or cw != size:
        x = resize_bicubic(img, size)
        img = (np.clip(x, 0.0, 255.0) + np.float32(0.5)).astype(np.uint8)
    return img, (h, w)


def prepare_depth(s: bytes, ok: bool, rgb_hw, p: tuple, cfg: AugmentConfig) -> np.ndarray:
    """uint16 PNG -> (S, S, 2) float32 [depth * valid, valid] under the RGB frame's crop."""
    size = cfg.image_size
    if not ok:
        return np.zeros((size, size, 2), np.float32)
    d = decode_depth(s)
    dh, dw = d.shape
    top, left, ch, cw = (int(v) for v in crop_box(rgb_hw[0], rgb_hw[1], *p))
    sy, sx = np.float32(dh) / np.float32(rgb_hw[0]), np.float32(dw) / np.float32(rgb_hw[1])

    def scale(v, k):
        return int(np.round(np.float32(v) * k))

    top_d = min(max(scale(top, sy), 0), dh - 1)
    left_d = min(max(scale(left, sx), 0), dw - 1)
    ch_d = min(max(1, scale(ch, sy)), dh - top_d)
    cw_d = min(max(1, scale(cw, sx)), dw - left_d)
    d = d[top_d : top_d + ch_d, left_d : left_d + cw_d]
    valid = (np.isfinite(d) & (d > 0)).astype(np.float32)
    stack = np.stack([np.where(valid > 0, d, np.float32(0)), valid], -1)
    return resize_bilinear(stack, size)


def transform_intrinsics(k, rgb_hw, side, top_u, left_u, centre, angle, cfg: AugmentConfig):
    """(N, 3, 3) intrinsics of source frames -> of the output frames (augment's);
    ``rgb_hw`` (N, 2), per-frame draws (N,); zeros for unknown or undecoded frames."""
    rgb_hw = np.asarray(rgb_hw, np.int64)
    top, left, ch, cw = crop_box(rgb_hw[:, 0], rgb_hw[:, 1], side, top_u, left_u, centre)
    sx = np.float32(cfg.image_size) / np.maximum(cw, 1).astype(np.float32)
    sy = np.float32(cfg.image_size) / np.maximum(ch, 1).astype(np.float32)
    z, o = np.zeros_like(sx), np.ones_like(sx)
    shift = np.stack(
        [
            np.stack([sx, z, -left.astype(np.float32) * sx], -1),
            np.stack([z, sy, -top.astype(np.float32) * sy], -1),
            np.stack([z, z, o], -1),
        ],
        -2,
    )
    out = rotation_affine(cfg.image_size, angle) @ (shift @ k.astype(np.float32))
    known = np.any(k != 0, axis=(-2, -1)) & (rgb_hw[:, 0] > 0)
    return np.where(known[:, None, None], out, np.float32(0)).astype(np.float32)


def finish_view(frames, valid, angle, jitter_u, cfg: AugmentConfig, rotate_it: bool):
    """Rotation and colour jitter of one view's (F, S, S, 3) uint8 frames -> uint8.

    Frames that are not ``valid`` (F,) come out as zeros, as in the TensorFlow version,
    which computes them and then multiplies by 0; here they are not computed at all.
    """
    out = np.zeros_like(frames)
    keep = np.flatnonzero(valid)
    if keep.size == 0:
        return out
    f = frames[keep]
    x = rotate(f, angle, 255.0) if rotate_it else f.astype(np.float32) / np.float32(255.0)
    u = jitter_u[keep].astype(np.float32)
    for i, j in enumerate(keep):
        # One frame at a time: the jitter's temporaries then stay in cache (1.4x faster
        # than the whole view at once; the math is per frame, so the values are the same).
        y = A.color_jitter(x[i : i + 1], u[i : i + 1], cfg, NP) if cfg.jitters else x[i : i + 1]
        out[j] = A.to_uint8(y, NP)[0]
    return out


def view_params(cfg: AugmentConfig, train: bool) -> list[float]:
    """The crop side of each view (as ``pipeline._frame_params``)."""
    sides = []
    for v in range(V):
        if train:
            crop = v == EXTERNAL or cfg.crop_wrist
            sides.append(math.sqrt(cfg.crop_area) if crop else 1.0)
        else:
            crop = v == EXTERNAL or cfg.eval_crop_wrist
            sides.append(math.sqrt(cfg.eval_crop_area) if crop else 1.0)
    return sides
