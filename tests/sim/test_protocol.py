"""Evaluation protocol presets and the policy's view (flip, centre crop) without simulating."""

import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.data import augment_np
from gam_jax.sim import evaluator, protocol


def test_libero_preset_carries_the_reference_numbers():
    # The reference's openvla_50: 50 trials, seed 7, 10 wait steps; our training pipeline's
    # evaluation crop (area 0.9); no flip (our frames are upright).
    p = protocol.get("libero")
    assert (p.episodes, p.seed, p.wait_steps, p.crop_area, p.flip) == (50, 7, 10, 0.9, "none")
    cfg = evaluator.EvalConfig.from_protocol("libero", suite="lift_can", episodes=None)
    assert (cfg.episodes, cfg.seed, cfg.wait_steps, cfg.crop_area) == (50, 7, 10, 0.9)
    assert cfg.protocol == "libero" and len(evaluator.Plan.of(cfg)) == 50
    # Options given override the preset; the default preset is the old behaviour.
    cfg = evaluator.EvalConfig.from_protocol("libero", episodes=3, wait_steps=0, flip="rotate180")
    assert (cfg.episodes, cfg.wait_steps, cfg.flip, cfg.seed) == (3, 0, "rotate180", 7)
    d = evaluator.EvalConfig.from_protocol("default")
    assert d == evaluator.EvalConfig()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"wait_steps": -1}, "EvalConfig: wait_steps must be >= 0, got -1"),
        ({"crop_area": 0.1}, r"EvalConfig: crop_area must be in \[0.25, 1\], got 0.1"),
        ({"flip": "upside"}, "EvalConfig: flip must be one of .*got 'upside'"),
        ({"window": -2}, "EvalConfig.window must be >= 0"),
        ({"max_steps": 0}, "EvalConfig.max_steps must be >= 1 or None, got 0"),
    ],
)
def test_bad_settings_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        evaluator.EvalConfig(**kwargs)


def test_unknown_protocol_lists_the_valid_ones():
    with pytest.raises(
        ValueError, match=r"unknown evaluation protocol 'openvla'; valid: \['default', 'libero'\]"
    ):
        evaluator.EvalConfig.from_protocol("openvla")


def test_centre_crop_matches_the_training_pipelines_evaluation_crop():
    """policy_images (on device) gives the frames the numpy data pipeline gives in
    evaluation mode: same window (224 -> 213 px, offset 5), same bicubic taps."""
    assert protocol.crop_window(224, 0.9) == (5, 213)  # round(224 * 0.948683 = 212.505)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (2, 2, 32, 32, 3), dtype=np.uint8)
    got = np.asarray(protocol.policy_images(jnp.asarray(img), crop_area=0.9))
    top, left, ch, cw = (int(v) for v in augment_np.crop_box(32, 32, np.sqrt(0.9), 0, 0, True))
    assert (top, ch) == protocol.crop_window(32, 0.9) == (1, 30)
    for n in range(2):
        for v in range(2):
            x = augment_np.resize_bicubic(img[n, v, top : top + ch, left : left + cw], 32)
            want = (np.clip(x, 0.0, 255.0) + np.float32(0.5)).astype(np.uint8)
            diff = np.abs(got[n, v].astype(int) - want)
            assert diff.max() <= 1 and (diff == 0).mean() > 0.99, (n, v, diff.max())
    assert got.dtype == np.uint8 and got.shape == img.shape


@pytest.mark.parametrize("crop_area", [1.0, 0.9])
def test_frames_rendered_larger_are_formed_like_training_frames(crop_area):
    """Cameras rendering at the demonstrations' side R, resized to the policy's S on the
    device, give the frames the data pipeline makes of a demonstration frame of side R
    (augment_np.prepare_rgb: crop, bicubic resize, uint8 rounding), 96 -> 84 as in
    first-hour-gpu; a camera rendering at S directly has no downsampling filter."""
    import io

    from PIL import Image

    from gam_jax.data.augment import AugmentConfig

    def encode_png(x):  # lossless: the pipeline decodes exactly these pixels
        buf = io.BytesIO()
        Image.fromarray(x).save(buf, format="PNG")
        return buf.getvalue()

    R, S = 96, 84
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (2, 2, R, R, 3), dtype=np.uint8)
    got = np.asarray(protocol.policy_images(jnp.asarray(img), crop_area, size=S))
    assert got.shape == (2, 2, S, S, 3) and got.dtype == np.uint8
    aug = AugmentConfig(image_size=S, eval_crop_area=crop_area, eval_jpeg=False)
    p = (np.sqrt(crop_area), 0.0, 0.0, True)  # view_params' side, centre crop (evaluation)
    for n in range(2):
        for v in range(2):
            want, hw = augment_np.prepare_rgb(encode_png(img[n, v]), True, p, aug, False)
            assert hw == (R, R)
            diff = np.abs(got[n, v].astype(int) - want)
            assert diff.max() <= 1 and (diff == 0).mean() > 0.99, (n, v, diff.max())
    # The size of the frames themselves (no resize) is the identity without a crop.
    same = protocol.policy_images(jnp.asarray(img), 1.0, size=R)
    np.testing.assert_array_equal(np.asarray(same), img)
    with pytest.raises(ValueError, match="EvalConfig.image_size"):
        evaluator.EvalConfig(image_size=4)


def test_flips_and_identity():
    img = np.arange(2 * 4 * 4 * 3, dtype=np.uint8).reshape(2, 4, 4, 3)
    f = lambda flip: np.asarray(protocol.policy_images(jnp.asarray(img), 1.0, flip))  # noqa: E731
    np.testing.assert_array_equal(f("none"), img)
    np.testing.assert_array_equal(f("vertical"), img[:, ::-1])
    np.testing.assert_array_equal(f("horizontal"), img[:, :, ::-1])
    np.testing.assert_array_equal(f("rotate180"), np.rot90(img, 2, axes=(1, 2)))


def test_crop_wrist_false_crops_the_external_view_alone():
    """The training pipeline crops the external view only (AugmentConfig.crop_wrist False):
    with crop_wrist False, view 0 is centre-cropped and resized, view 1 only resized."""
    R, S = 32, 28
    img = np.random.default_rng(2).integers(0, 256, (3, 2, R, R, 3), dtype=np.uint8)
    x = jnp.asarray(img)
    got = np.asarray(protocol.policy_images(x, 0.9, size=S, crop_wrist=False))
    both = np.asarray(protocol.policy_images(x, 0.9, size=S))
    none = np.asarray(protocol.policy_images(x, 1.0, size=S))
    assert got.shape == (3, 2, S, S, 3)
    np.testing.assert_array_equal(got[:, 0], both[:, 0])
    np.testing.assert_array_equal(got[:, 1], none[:, 1])
    assert np.abs(both[:, 1].astype(int) - none[:, 1]).mean() > 5  # the crop does change it
    # Flips apply to every view either way.
    flipped = np.asarray(protocol.policy_images(x, 0.9, "vertical", S, crop_wrist=False))
    np.testing.assert_array_equal(flipped, np.asarray(protocol.policy_images(
        jnp.asarray(img[:, :, ::-1]), 0.9, size=S, crop_wrist=False)))  # fmt: skip
