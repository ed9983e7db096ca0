"""The numpy twins of augment.py's TensorFlow ops, op by op, on the same inputs and draws."""

import numpy as np
import pytest

from gam_jax.data import augment as A
from gam_jax.data import augment_np as anp
from gam_jax.data.fixtures.images import scene
from gam_jax.data.tf_setup import tf
from gam_jax.data.writer import encode_jpeg, encode_png16


@pytest.fixture(scope="module")
def t():
    return tf()


@pytest.mark.parametrize("shape", [(37, 53), (64, 64), (256, 320)])
def test_resize_kernels(t, shape):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
    for size in (24, 224):
        want = t.raw_ops.ResizeBicubic(
            images=img[None], size=[size, size], align_corners=False, half_pixel_centers=True
        )[0].numpy()
        np.testing.assert_allclose(anp.resize_bicubic(img, size), want, rtol=0, atol=2e-3)
        d = rng.random((*shape, 2), dtype=np.float32)
        want = t.image.resize(d, [size, size], method="bilinear").numpy()
        np.testing.assert_allclose(anp.resize_bilinear(d, size), want, rtol=0, atol=1e-5)


def test_decoding_and_checks(t):
    img = scene(48, 40, 3)
    jpg = encode_jpeg(img)
    np.testing.assert_array_equal(anp.decode_rgb(jpg), t.io.decode_jpeg(jpg, channels=3).numpy())
    mm = (np.arange(48 * 40, dtype=np.uint16).reshape(48, 40) * 7) % 60000
    png = encode_png16(mm)
    want = A.decode_depth(t.constant(png)).numpy()
    np.testing.assert_array_equal(anp.decode_depth(png), want)
    for s in (jpg, png, jpg[:-40], png[:-3], b"", b"\xff\xd8\xff" + b"x" * 40):
        present, ok = A.frame_status(t.constant(s))
        assert anp.frame_status(s) == (bool(present), bool(ok)), s[:8]


def test_crop_box_and_intrinsics(t):
    rng = np.random.default_rng(1)
    n = 64
    h, w = rng.integers(20, 300, n), rng.integers(20, 300, n)
    side = rng.choice([1.0, np.sqrt(0.9), 0.7], n).astype(np.float32)
    top_u, left_u = rng.random(n, dtype=np.float32), rng.random(n, dtype=np.float32)
    angle = rng.uniform(-5, 5, n).astype(np.float32)
    for centre in (False, True):
        p = A.ViewParams(t.constant(side), t.constant(top_u), t.constant(left_u), 0.0, centre)
        want = [x.numpy() for x in A.crop_box(t.constant(h, t.int32), t.constant(w, t.int32), p)]
        got = anp.crop_box(h, w, side, top_u, left_u, centre)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
        k = np.tile(np.array([[50.0, 0, 20], [0, 55, 18], [0, 0, 1]], np.float32), (n, 1, 1))
        k[::7] = 0  # unknown
        hw = np.stack([h, w], -1).astype(np.int32)
        hw[::5] = 0  # not decoded
        cfg = A.AugmentConfig(image_size=32)
        pa = A.ViewParams(*(t.constant(x) for x in (side, top_u, left_u, angle)), centre=centre)
        want = A.transform_intrinsics(t.constant(k), t.constant(hw), pa, cfg).numpy()
        got = anp.transform_intrinsics(k, hw, side, top_u, left_u, centre, angle, cfg)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_rotation_and_colour_finish(t):
    rng = np.random.default_rng(2)
    frames = np.stack([scene(32, 32, i) for i in range(5)])
    x = frames.astype(np.float32) / 255.0
    want = A.rotate(t.constant(x), 4.0).numpy()
    np.testing.assert_allclose(anp.rotate(frames, 4.0, 255.0), want, rtol=0, atol=1e-5)
    np.testing.assert_allclose(anp.rotate(x, -3.0), A.rotate(t.constant(x), -3.0), atol=1e-5)
    cfg = A.AugmentConfig(image_size=32)
    valid = np.array([True, True, False, True, True])
    u = rng.random((5, 4), dtype=np.float32)
    for rot in (True, False):
        want = A._view_finisher(cfg, True, rot)(frames, valid, 4.0, u).numpy()
        got = anp.finish_view(frames, valid, np.float32(4.0), u, cfg, rot)
        d = np.abs(got.astype(np.int16) - want.astype(np.int16))
        # XLA fuses the colour math in another order: a value near a .5 boundary may
        # round the other way; nothing further apart.
        assert d.max() <= 1 and (d > 0).mean() < 0.01, (rot, d.max(), (d > 0).mean())
        assert not got[2].any()  # an invalid frame is black
