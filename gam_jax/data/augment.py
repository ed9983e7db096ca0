"""Frame decoding and the paper's augmentation profile, as stateless TensorFlow ops.

Per sample and view, one crop window (and, on the external view, one rotation angle)
is shared by all frames, as in the reference loader; colour jitter is drawn per
frame (``jitter_per_frame``, the reference behaviour) or per view. The order follows
the reference: JPEG round trip -> crop -> bicubic resize to S -> rotation (external
view) -> brightness, contrast, saturation, hue, each clamped to [0, 1] as
torchvision does (brightness multiplies; contrast blends with the grey mean;
saturation with the per-pixel grey; hue shifts in HSV). Evaluation: JPEG round trip,
centre crop, resize.

Two stages: decoding, cropping and resizing work on frames of any size; rotation,
jitter and the uint8 conversion then run on the fixed (S, S) frames of a whole sample
in one XLA-compiled function (``AugmentConfig.xla``), which fuses the per-pixel
arithmetic that costs most on the host.

Depth follows the same crop and rotation with validity-weighted bilinear resampling,
and the intrinsics follow the same geometry (crop shift, resize scale, then the
rotation's pixel affine), again as the reference does.

Every random number comes from ``tf.random.stateless_uniform`` with a per-sample
seed, so the same seed gives the same augmentation in any order, on any run.
"""

from __future__ import annotations

import dataclasses
import functools
import math

from gam_jax.data.tf_setup import tf

EXTERNAL, WRIST = 0, 1
GREY = (0.2989, 0.587, 0.114)  # torchvision rgb_to_grayscale weights


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Image augmentation. Defaults are the paper's profile (model spec section 5).

    ``crop_area`` is the random-resized-crop area at aspect ratio 1 (side
    ``sqrt(area)``); ``jpeg_quality`` 0 turns the JPEG round trip off, and
    ``jpeg_reencode_jpeg`` False skips it for frames stored as JPEG already (they
    carry compression artefacts; the round trip costs about as much as decoding).
    ``crop_wrist`` / ``eval_crop_wrist`` follow the reference: the wrist view is not
    cropped in training but centre-cropped in evaluation. ``bicubic`` picks the resize
    kernel (see :func:`resize_bicubic`); ``xla`` compiles the fixed-size stage.
    ``on_device`` leaves rotation and colour jitter to the trainer's jitted step
    (:mod:`gam_jax.data.jit_augment`): batches then carry ``aug_angle`` and
    ``aug_jitter``.
    """

    image_size: int = 224
    crop_area: float = 0.9
    eval_crop_area: float = 0.9
    rotation_deg: float = 5.0
    brightness: float = 0.3
    contrast: tuple[float, float] = (0.6, 1.4)
    saturation: tuple[float, float] = (0.5, 1.5)
    hue: float = 0.05
    jpeg_quality: int = 95
    jpeg_reencode_jpeg: bool = False
    eval_jpeg: bool = True
    crop_wrist: bool = False
    eval_crop_wrist: bool = True
    jitter_per_frame: bool = True
    bicubic: str = "tf"
    xla: bool = True
    on_device: bool = False

    def __post_init__(self):
        if self.image_size < 8:
            raise ValueError(f"AugmentConfig.image_size must be >= 8, got {self.image_size}")
        for f in ("crop_area", "eval_crop_area"):
            if not 0.25 <= getattr(self, f) <= 1.0:
                raise ValueError(f"AugmentConfig.{f} must be in [0.25, 1], got {getattr(self, f)}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError(
                f"AugmentConfig.jpeg_quality must be in [0, 100], got {self.jpeg_quality}"
            )
        if not 0 <= self.hue <= 0.5:
            raise ValueError(f"AugmentConfig.hue must be in [0, 0.5], got {self.hue}")
        for f in ("contrast", "saturation"):
            lo, hi = getattr(self, f)
            if not 0 <= lo <= hi:
                raise ValueError(f"AugmentConfig.{f} must be (lo, hi) with 0 <= lo <= hi")
        if self.brightness < 0 or self.rotation_deg < 0:
            raise ValueError("AugmentConfig.brightness and rotation_deg must be >= 0")
        if self.bicubic not in ("tf", "torch"):
            raise ValueError(f"AugmentConfig.bicubic must be 'tf' or 'torch', got {self.bicubic!r}")

    @classmethod
    def none(cls, image_size: int = 224) -> AugmentConfig:
        """Resize only, in training and evaluation: no crop, JPEG, rotation or jitter."""
        return cls(
            image_size=image_size,
            crop_area=1.0,
            eval_crop_area=1.0,
            rotation_deg=0.0,
            brightness=0.0,
            contrast=(1.0, 1.0),
            saturation=(1.0, 1.0),
            hue=0.0,
            jpeg_quality=0,
            eval_crop_wrist=False,
        )

    @property
    def jitters(self) -> bool:
        return (
            self.brightness > 0
            or self.contrast != (1.0, 1.0)
            or self.saturation != (1.0, 1.0)
            or self.hue > 0
        )


# --- frame checks and decoding ---------------------------------------------------------


def _tail_has(s, marker: bytes, window: int):
    """Whether ``marker`` ends within the last ``window`` bytes of ``s`` (scalar string)."""
    t = tf()
    n = t.strings.length(s)
    pos = t.maximum(n - len(marker) - t.range(window), 0)
    tails = t.strings.substr(t.fill([window], s), pos, t.fill([window], len(marker)))
    return t.reduce_any(t.equal(tails, marker))


def is_jpeg(s):
    """Structural JPEG check that never raises: SOI at the start, EOI near the end."""
    t = tf()
    return (t.strings.substr(s, 0, 3) == b"\xff\xd8\xff") & _tail_has(s, b"\xff\xd9", 16)


def is_png(s):
    """PNG signature at the start and the IEND chunk at the end."""
    t = tf()
    return (t.strings.substr(s, 0, 8) == b"\x89PNG\r\n\x1a\n") & _tail_has(s, b"IEND\xaeB`\x82", 1)


def frame_status(s):
    """(present, ok) of an encoded frame: ``b""`` is absent; ok means decodable."""
    t = tf()
    present = t.strings.length(s) > 0
    return present, present & (is_jpeg(s) | is_png(s))


def decode_rgb(s):
    """Encoded JPEG/PNG frame (checked with :func:`frame_status`) -> (h, w, 3) uint8."""
    t = tf()
    return t.cond(
        is_png(s),
        lambda: t.io.decode_png(s, channels=3),
        lambda: t.io.decode_jpeg(s, channels=3),
    )


def decode_depth(s):
    """uint16 PNG in millimetres -> (h, w) float32 metres (0 = invalid)."""
    t = tf()
    # decode_image would silently return uint8 for a 16-bit PNG.
    d = t.io.decode_png(s, channels=1, dtype=t.uint16)
    return t.cast(d[..., 0], t.float32) / 1000.0


# --- geometry ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ViewParams:
    """Random draws of one view of one sample (tensors or floats)."""

    side: float  # crop side as a fraction of the frame (1 = no crop)
    top_u: object  # uniform [0, 1): where the crop window sits
    left_u: object
    angle_deg: object
    centre: bool = False  # evaluation: the window sits in the middle


def crop_box(h, w, p: ViewParams):
    """(top, left, ch, cw) int32 crop window of an (h, w) frame, reference rounding."""
    t = tf()
    hf, wf = t.cast(h, t.float32), t.cast(w, t.float32)
    ch = t.maximum(1, t.cast(t.round(hf * p.side), t.int32))
    cw = t.maximum(1, t.cast(t.round(wf * p.side), t.int32))
    if p.centre:
        return (h - ch) // 2, (w - cw) // 2, ch, cw
    top = t.cast(t.floor(p.top_u * t.cast(h - ch + 1, t.float32)), t.int32)
    left = t.cast(t.floor(p.left_u * t.cast(w - cw + 1, t.float32)), t.int32)
    return t.minimum(top, h - ch), t.minimum(left, w - cw), ch, cw


def rotation_affine(size: int, angle_deg):
    """(..., 3, 3) forward pixel affine of rotating content ``angle_deg`` (...,)
    counter-clockwise about the centre (torchvision's direction; the reference's
    intrinsics update)."""
    t = tf()
    th = t.cast(angle_deg, t.float32) * (math.pi / 180.0)
    a, b = t.cos(th), t.sin(th)
    c = (size - 1) * 0.5
    zero, one = t.zeros_like(a), t.ones_like(a)
    return t.stack(
        [
            t.stack([a, b, (1 - a) * c - b * c], -1),
            t.stack([-b, a, b * c + (1 - a) * c], -1),
            t.stack([zero, zero, one], -1),
        ],
        -2,
    )


def rotation_taps(size: int, angle_deg, xp=None):
    """The four bilinear taps of rotating an (S, S) frame ``angle_deg`` (scalar)
    counter-clockwise about the centre: [(row, col, weight)], each (S, S).

    Rows and columns are the clamped source neighbours of every output pixel; the
    weight is zero where a neighbour lies outside the frame (torchvision ``rotate``
    with ``fill=0``). ``xp`` as in :func:`color_jitter`.
    """
    xp = xp or TF_NP
    th = xp.astype(angle_deg, xp.float32) * (math.pi / 180.0)
    a, b = xp.cos(th), xp.sin(th)
    c = (size - 1) * 0.5
    r = xp.arange(size, dtype=xp.float32)
    ii, jj = xp.meshgrid(r, r, indexing="ij")
    u = a * (jj - c) - b * (ii - c) + c  # output -> source column
    v = b * (jj - c) + a * (ii - c) + c  # output -> source row
    u0, v0 = xp.floor(u), xp.floor(v)
    fu, fv = u - u0, v - v0
    u0, v0 = xp.astype(u0, xp.int32), xp.astype(v0, xp.int32)
    taps = []
    for dv, du, w in (
        (0, 0, (1 - fu) * (1 - fv)),
        (0, 1, fu * (1 - fv)),
        (1, 0, (1 - fu) * fv),
        (1, 1, fu * fv),
    ):
        uu, vv = u0 + du, v0 + dv
        inside = (uu >= 0) & (uu < size) & (vv >= 0) & (vv < size)
        row, col = xp.clip(vv, 0, size - 1), xp.clip(uu, 0, size - 1)
        taps.append((row, col, w * xp.astype(inside, xp.float32)))
    return taps


def rotate(x, angle_deg):
    """(n, S, S, ch) float32 rotated about the centre, bilinear, zeros outside.

    Gathers the four neighbours of each output pixel's source point
    (:func:`rotation_taps`) from the frames flattened to (n, S * S, ch).
    """
    t = tf()
    n, size, ch = t.shape(x)[0], x.shape[1], x.shape[-1]
    flat = t.reshape(x, [n, size * size, ch])
    out = t.zeros([n, size * size, ch], x.dtype)
    for row, col, w in rotation_taps(size, angle_deg):
        g = t.gather(flat, t.reshape(row * size + col, [-1]), axis=1)
        out += g * t.reshape(w, [1, -1, 1])
    return t.reshape(out, [n, size, size, ch])


def _cubic_taps(n_in, n_out, a: float = -0.75):
    """(n_out, 4) source indices (clamped) and Keys-cubic weights of a half-pixel resize."""
    t = tf()
    src = (t.range(n_out, dtype=t.float32) + 0.5) * (t.cast(n_in, t.float32) / n_out) - 0.5
    f = t.floor(src)
    d = src - f

    def near(x):  # |x| <= 1
        return ((a + 2) * x - (a + 3)) * x * x + 1

    def far(x):  # 1 < |x| < 2
        return ((a * x - 5 * a) * x + 8 * a) * x - 4 * a

    w = t.stack([far(d + 1), near(d), near(1 - d), far(2 - d)], -1)
    idx = t.clip_by_value(t.cast(f, t.int32)[:, None] + t.range(-1, 3)[None], 0, n_in - 1)
    return idx, w


def resize_bicubic(img, size: int, kernel: str = "tf"):
    """(h, w, ch) float32 or uint8 -> (S, S, ch) float32 bicubic with half-pixel
    centres, no antialias. (TensorFlow's kernel reads uint8 itself: no cast pass.)

    ``kernel="torch"`` is ``torch.nn.functional.interpolate(mode="bicubic",
    align_corners=False)`` exactly (Keys a = -0.75, clamped borders; separable 4-tap
    gathers, about 4x the cost). ``"tf"`` is TensorFlow's fused kernel, which uses
    a = -0.5 with half-pixel centres: slightly softer, values within a few percent.
    """
    t = tf()
    if kernel == "tf":
        return t.raw_ops.ResizeBicubic(
            images=img[None], size=[size, size], align_corners=False, half_pixel_centers=True
        )[0]
    img = t.cast(img, t.float32)
    ix, wx = _cubic_taps(t.shape(img)[1], size)
    x = t.reduce_sum(t.gather(img, ix, axis=1) * wx[None, :, :, None], axis=2)
    iy, wy = _cubic_taps(t.shape(img)[0], size)
    return t.reduce_sum(t.gather(x, iy, axis=0) * wy[:, :, None, None], axis=1)


# --- colour ------------------------------------------------------------------------------
#
# The colour math (and the rotation taps above) is written once over an array namespace
# ``xp``: :data:`TF_NP` (TensorFlow, the host pipeline; the default) or
# :data:`gam_jax.data.jit_augment.JNP` (jax.numpy, inside the trainer's jit).


class _TFNumpy:
    """TensorFlow ops under the few jax.numpy names the shared math uses."""

    def __getattr__(self, name):
        return getattr(tf(), name)

    @staticmethod
    def clip(x, lo, hi):
        return tf().clip_by_value(x, lo, hi)

    @staticmethod
    def astype(x, dtype):
        return tf().cast(x, dtype)

    @staticmethod
    def arange(n, dtype):
        return tf().range(n, dtype=dtype)

    @staticmethod
    def mean_grey(x):
        """(F, S, S, 3) -> (F, 1, 1, 1) mean grey level, as one matrix-vector product."""
        t = tf()
        size = x.shape[-2]
        w = t.tile(t.constant(GREY, x.dtype), [size * size]) / float(size * size)
        return t.linalg.matvec(t.reshape(x, [-1, size * size * 3]), w)[:, None, None, None]


TF_NP = _TFNumpy()


def _grey(x):
    return x[..., 0:1] * GREY[0] + x[..., 1:2] * GREY[1] + x[..., 2:3] * GREY[2]


def _hue_shift(x, delta, xp):
    """torchvision ``adjust_hue`` (RGB -> HSV, h += delta mod 1, -> RGB), x in [0, 1].

    Written with the max/min/chroma form of the conversion and explicit wrap-arounds
    instead of ``floormod``, which XLA's CPU backend runs about 6x slower.
    """
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    mx = xp.maximum(xp.maximum(r, g), b)
    c = mx - xp.minimum(xp.minimum(r, g), b)
    inv = xp.where(c > 0, 1.0 / xp.where(c > 0, c, 1.0), 0.0)
    h = xp.where(
        mx == r, (g - b) * inv, xp.where(mx == g, 2.0 + (b - r) * inv, 4.0 + (r - g) * inv)
    )
    h = h + 6.0 * delta  # six hue sectors; |delta| <= 0.5 keeps h in (-4, 9)
    h = xp.where(h < 0, h + 6.0, xp.where(h >= 6.0, h - 6.0, h))
    out = []
    for n in (5.0, 3.0, 1.0):  # R, G, B
        k = n + h
        k = xp.where(k >= 6.0, k - 6.0, k)
        out.append(mx - c * xp.clip(xp.minimum(k, 4.0 - k), 0.0, 1.0))
    return xp.stack(out, axis=-1)


def color_jitter(x, u, cfg: AugmentConfig, xp=None):
    """(F, S, S, 3) float32 in [0, 1], u: (F, 4) uniforms -> jittered frames.

    ``xp`` is the array namespace the ops come from: TensorFlow (:data:`TF_NP`, the
    default) or jax.numpy (:data:`gam_jax.data.jit_augment.JNP`).
    """
    xp = xp or TF_NP

    def f(k):  # a per-frame factor broadcast over (S, S, 1)
        return u[..., k][..., None, None, None]

    if cfg.brightness > 0:
        lo, hi = max(0.0, 1.0 - cfg.brightness), 1.0 + cfg.brightness
        x = xp.clip(x * (lo + (hi - lo) * f(0)), 0.0, 1.0)
    if cfg.contrast != (1.0, 1.0):
        c = cfg.contrast[0] + (cfg.contrast[1] - cfg.contrast[0]) * f(1)
        x = xp.clip(c * x + (1 - c) * xp.mean_grey(x), 0.0, 1.0)
    if cfg.saturation != (1.0, 1.0):
        s = cfg.saturation[0] + (cfg.saturation[1] - cfg.saturation[0]) * f(2)
        x = xp.clip(s * x + (1 - s) * _grey(x), 0.0, 1.0)
    if cfg.hue > 0:
        x = _hue_shift(x, ((2 * u[..., 3] - 1) * cfg.hue)[..., None, None], xp)
    return x


def to_uint8(x, xp=None):
    """[0, 1] float -> uint8, rounded half up.

    Through int32: XLA's CPU backend converts float32 -> int32 with vector instructions
    but float32 -> uint8 one element at a time (about 2x the cost of the whole cast).
    The value is in [0.5, 255.5] after the clip, so both paths truncate to the same byte.
    """
    xp = xp or TF_NP
    return xp.astype(xp.astype(xp.clip(x, 0.0, 1.0) * 255.0 + 0.5, xp.int32), xp.uint8)


def depth_from_stack(x, xp=None):
    """(..., 2) resampled [depth * valid, valid] -> depth (...) metres, mask (...):
    valid where the resampled weight is above 0.5, depth re-divided by it."""
    xp = xp or TF_NP
    w = x[..., 1]
    mask = w > 0.5
    return xp.where(mask, x[..., 0] / xp.maximum(w, 1e-6), 0.0), mask


# --- stage 1: any-size frames -> (S, S) ---------------------------------------------------


def prepare_rgb(s, ok, p: ViewParams, cfg: AugmentConfig, train: bool):
    """One encoded frame -> ((S, S, 3) uint8, (2,) int32 source h, w).

    Frames stay uint8 here (a quarter of float32's memory traffic): a resized frame is
    rounded once more than in the reference, half a grey level. Absent or unreadable
    frames (``ok`` False) give zeros and size (0, 0).
    """
    t = tf()
    size = cfg.image_size

    def run():
        img = decode_rgb(s)
        hw = t.shape(img)[:2]
        quality = cfg.jpeg_quality if (train or cfg.eval_jpeg) else 0
        if 0 < quality < 100:
            redo = is_png(s) | t.constant(cfg.jpeg_reencode_jpeg)
            img = t.cond(redo, lambda: t.image.adjust_jpeg_quality(img, quality), lambda: img)
        top, left, ch, cw = crop_box(hw[0], hw[1], p)
        img = img[top : top + ch, left : left + cw]

        def resize():
            x = resize_bicubic(img, size, cfg.bicubic)  # uint8 in, float32 out
            return t.cast(t.clip_by_value(x, 0.0, 255.0) + 0.5, t.uint8)

        same = (ch == size) & (cw == size)
        img = t.cond(same, lambda: t.ensure_shape(img, [size, size, 3]), resize)
        return img, hw

    return t.cond(ok, run, lambda: (t.zeros([size, size, 3], t.uint8), t.zeros([2], t.int32)))


def prepare_depth(s, ok, rgb_hw, p: ViewParams, cfg: AugmentConfig):
    """uint16 PNG depth -> (S, S, 2) float32 [depth * valid, valid], the RGB crop."""
    t = tf()
    size = cfg.image_size

    def run():
        d = decode_depth(s)
        dh, dw = t.shape(d)[0], t.shape(d)[1]
        # The crop was drawn on the RGB frame: map it to the depth resolution.
        top, left, ch, cw = crop_box(rgb_hw[0], rgb_hw[1], p)
        sy = t.cast(dh, t.float32) / t.cast(rgb_hw[0], t.float32)
        sx = t.cast(dw, t.float32) / t.cast(rgb_hw[1], t.float32)

        def scale(v, k):
            return t.cast(t.round(t.cast(v, t.float32) * k), t.int32)

        top_d = t.clip_by_value(scale(top, sy), 0, dh - 1)
        left_d = t.clip_by_value(scale(left, sx), 0, dw - 1)
        ch_d = t.minimum(t.maximum(1, scale(ch, sy)), dh - top_d)
        cw_d = t.minimum(t.maximum(1, scale(cw, sx)), dw - left_d)
        d = d[top_d : top_d + ch_d, left_d : left_d + cw_d]
        valid = t.cast(t.math.is_finite(d) & (d > 0), t.float32)
        stack = t.stack([t.where(valid > 0, d, 0.0), valid], axis=-1)
        return t.image.resize(stack, [size, size], method="bilinear")

    return t.cond(ok, run, lambda: t.zeros([size, size, 2]))


def transform_intrinsics(k, rgb_hw, p: ViewParams, cfg: AugmentConfig):
    """(N, 3, 3) intrinsics of the source RGB frames -> of the output frames.

    ``rgb_hw`` (N, 2) source sizes (0 for frames that were not decoded: their
    intrinsics become zeros, as do unknown, all-zero ones); the fields of ``p`` are
    (N,) tensors, ``p.angle_deg`` 0 where a frame is not rotated.
    """
    t = tf()
    top, left, ch, cw = crop_box(rgb_hw[:, 0], rgb_hw[:, 1], p)
    sx = cfg.image_size / t.cast(t.maximum(cw, 1), t.float32)
    sy = cfg.image_size / t.cast(t.maximum(ch, 1), t.float32)
    zero, one = t.zeros_like(sx), t.ones_like(sx)
    shift = t.stack(
        [
            t.stack([sx, zero, -t.cast(left, t.float32) * sx], -1),
            t.stack([zero, sy, -t.cast(top, t.float32) * sy], -1),
            t.stack([zero, zero, one], -1),
        ],
        -2,
    )
    out = rotation_affine(cfg.image_size, p.angle_deg) @ (shift @ k)
    known = t.reduce_any(t.not_equal(k, 0.0), axis=[-2, -1]) & (rgb_hw[:, 0] > 0)
    return t.where(known[:, None, None], out, t.zeros_like(k))


def prepare_rgb_frames(strings, p: ViewParams, cfg: AugmentConfig, train: bool):
    """(N,) encoded frames, (N,) per-frame crop draws in ``p`` ->
    frames (N, S, S, 3) uint8, source sizes (N, 2), present (N,), decodable (N,).

    One ``tf.map_fn`` over the frames keeps the graph small (tracing time grows with
    every op; an unrolled sample of 10 frames traced ten copies of the chain).
    """
    t = tf()
    size = cfg.image_size

    def one(args):
        s, side, top_u, left_u = args
        present, ok = frame_status(s)
        img, hw = prepare_rgb(s, ok, ViewParams(side, top_u, left_u, 0.0, p.centre), cfg, train)
        return img, hw, present, ok

    sig = (
        t.TensorSpec([size, size, 3], t.uint8),
        t.TensorSpec([2], t.int32),
        t.TensorSpec([], t.bool),
        t.TensorSpec([], t.bool),
    )
    return t.map_fn(one, (strings, p.side, p.top_u, p.left_u), fn_output_signature=sig)


def prepare_depth_frames(strings, rgb_ok, rgb_hw, p: ViewParams, cfg: AugmentConfig):
    """(N,) uint16 PNG depth frames of (N,) RGB frames -> (N, S, S, 2) weighted depth
    stacks, present (N,), decodable (N,)."""
    t = tf()
    size = cfg.image_size

    def one(args):
        s, okr, hw, side, top_u, left_u = args
        present = t.strings.length(s) > 0
        ok = present & is_png(s)
        vp = ViewParams(side, top_u, left_u, 0.0, p.centre)
        return prepare_depth(s, ok & okr, hw, vp, cfg), present, ok

    sig = (
        t.TensorSpec([size, size, 2], t.float32),
        t.TensorSpec([], t.bool),
        t.TensorSpec([], t.bool),
    )
    return t.map_fn(
        one, (strings, rgb_ok, rgb_hw, p.side, p.top_u, p.left_u), fn_output_signature=sig
    )


# --- stage 2: fixed-size frames, one XLA function per sample ----------------------------


@functools.cache
def _view_finisher(cfg: AugmentConfig, train: bool, rotate_it: bool):
    t = tf()
    rotate_it = train and rotate_it

    def rotate_frames(x, angle):
        """x (F, S, S, 3) uint8 -> rotated (F, S, S, 3) float32 in [0, 1]."""
        return rotate(t.cast(x, t.float32) / 255.0, angle)

    def colour(x, valid, jitter_u):
        """x (F, S, S, 3) float32 in [0, 1] (or uint8), valid (F,), jitter_u (F, 4)
        -> (F, S, S, 3) uint8."""
        if x.dtype == t.uint8:
            x = t.cast(x, t.float32) / 255.0
        if train and cfg.jitters:
            x = color_jitter(x, jitter_u, cfg)
        return to_uint8(x * t.cast(valid, t.float32)[:, None, None, None])

    # One compiled call per view: XLA's CPU backend fuses two views' chains into one
    # loop that recomputes the colour math several times over (3x slower). For the
    # same reason the rotation is its own compiled call: fused with the jitter, XLA
    # keeps the four bilinear gathers in a pixel-major layout and re-reads them with a
    # stride in every colour step (2.4 vs 1.2 CPU ms a frame for both calls apart).
    colour_fn = t.function(colour, jit_compile=cfg.xla, autograph=False)
    if not rotate_it:
        return lambda x, valid, angle, jitter_u: colour_fn(x, valid, jitter_u)
    rotate_fn = t.function(rotate_frames, jit_compile=cfg.xla, autograph=False)
    return lambda x, valid, angle, jitter_u: colour_fn(rotate_fn(x, angle), valid, jitter_u)


@functools.cache
def _depth_finisher(cfg: AugmentConfig):
    t = tf()

    def finish(x, angle):
        """x (F, S, S, 2) [depth * valid, valid] -> depth (F, S, S), mask (F, S, S)."""
        return depth_from_stack(rotate(x, angle))

    return t.function(finish, jit_compile=cfg.xla, autograph=False)


def finish_rgb(frames, valid, angle, jitter_u, cfg: AugmentConfig, train: bool, rotate_views):
    """Rotation (views in ``rotate_views``), jitter, uint8 of all frames of a sample.

    frames (V, F, S, S, 3) uint8, valid (V, F), jitter_u (V, F, 4) -> (F, V, S, S, 3)
    uint8. Without rotation or jitter the frames pass through (absent ones are zeros).
    """
    t = tf()
    if not (train and (cfg.jitters or any(rotate_views))):
        return t.transpose(frames, [1, 0, 2, 3, 4])
    out = [
        _view_finisher(cfg, train, bool(rot))(frames[v], valid[v], angle, jitter_u[v])
        for v, rot in enumerate(rotate_views)
    ]
    return t.stack(out, axis=1)


def finish_depth(stack, angle, cfg: AugmentConfig, train: bool, rotate_views):
    """Rotation of the weighted depth stack (V, F, S, S, 2) and the validity threshold
    (0.5) -> depth (F, V, S, S) metres, mask (F, V, S, S)."""
    t = tf()
    depth, mask = [], []
    for v, rot in enumerate(rotate_views):
        x = stack[v]
        if train and rot:
            d, m = _depth_finisher(cfg)(x, angle)
        else:
            d, m = depth_from_stack(x)
        depth.append(d)
        mask.append(m)
    return t.stack(depth, axis=1), t.stack(mask, axis=1)
