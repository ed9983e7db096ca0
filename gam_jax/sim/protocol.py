"""Evaluation protocol presets and the policy's view of the cameras.

A protocol fixes what the reference's LIBERO evaluator fixes around the policy: trials per
task, the base seed, no-op wait steps at the start of an episode, the image flip and the
centre crop. :data:`PROTOCOLS` holds them by name; ``launch/evaluate.py --protocol libero``
uses one and lets single options override it.

The reference (``src/eval_libero_unified.py`` of cvlab-kaist/Geometric-Action-Model, preset
``openvla_50``, its default; the paper: "each task is evaluated over 50 randomized trials"):
50 trials per task, global seed 7 and environment seed 0, 10 wait steps with the no-op
action ``[0, 0, 0, 0, 0, 0, -1]`` (zero motion, gripper open) before the policy acts, step
limits per suite (220 spatial, 280 object, 300 goal, 520 long, 400 LIBERO-90) counted after
the wait, the OpenGL bottom-up frames flipped upright (plus a horizontal flip for policies
trained on raw LIBERO HDF5 frames) and a centre crop re-sized to the model's input size.
What carries over to our tasks and why: docs/sim.md, "Evaluation protocol".
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

FLIPS = ("none", "vertical", "horizontal", "rotate180")


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Settings an evaluation protocol fixes.

    episodes: trials per task and perturbation setting.
    seed: base seed (episode i draws its layout and noise from (seed, i)).
    wait_steps: no-op control steps (zero motion, gripper open) after reset, before the
      policy's first observation; not counted in the episode's step limit or length.
    crop_area: centre crop of the camera views, as a fraction of the image area (side
      ``sqrt(crop_area)``), re-sized to the policy's image size; 1 = no crop.
    crop_wrist: whether the wrist view (view 1) is cropped too; False crops the external
      view (view 0) alone and only resizes the wrist view, which is what the training
      pipeline's augmentation does by default (``AugmentConfig.crop_wrist``).
    flip: ``none``, ``vertical``, ``horizontal`` or ``rotate180`` (both) of the images the
      policy sees.
    """

    name: str
    episodes: int = 10
    seed: int = 0
    wait_steps: int = 0
    crop_area: float = 1.0
    crop_wrist: bool = True
    flip: str = "none"

    def __post_init__(self):
        check(self.name, self.episodes, self.wait_steps, self.crop_area, self.flip)


def check(where: str, episodes: int, wait_steps: int, crop_area: float, flip: str) -> None:
    """Raises ValueError naming ``where`` and the setting out of range."""
    if episodes < 1:
        raise ValueError(f"{where}: episodes must be >= 1, got {episodes}")
    if wait_steps < 0:
        raise ValueError(f"{where}: wait_steps must be >= 0, got {wait_steps}")
    if not 0.25 <= crop_area <= 1.0:
        raise ValueError(f"{where}: crop_area must be in [0.25, 1], got {crop_area}")
    if flip not in FLIPS:
        raise ValueError(f"{where}: flip must be one of {FLIPS}, got {flip!r}")


PROTOCOLS = {
    # What launch/evaluate.py did before protocols existed: quick, no wait, no crop.
    "default": Protocol("default"),
    # The reference's openvla_50 where it applies to our scene (docs/sim.md): 50 trials,
    # seed 7, 10 wait steps, the training pipeline's evaluation crop (area 0.9, both views,
    # gam_jax.data.augment.AugmentConfig.eval_crop_area); no flip (our frames are upright).
    "libero": Protocol("libero", episodes=50, seed=7, wait_steps=10, crop_area=0.9),
}


def get(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise ValueError(f"unknown evaluation protocol {name!r}; valid: {sorted(PROTOCOLS)}")
    return PROTOCOLS[name]


def crop_window(size: int, crop_area: float) -> tuple[int, int]:
    """(offset, side) of the centre crop of a ``size`` square frame, with the training
    pipeline's rounding (:func:`gam_jax.data.augment_np.crop_box`)."""
    from gam_jax.data import augment_np

    top, _, ch, _ = augment_np.crop_box(size, size, math.sqrt(crop_area), 0.0, 0.0, centre=True)
    return int(top), int(ch)


def policy_images(
    images: jnp.ndarray,
    crop_area: float = 1.0,
    flip: str = "none",
    size: int | None = None,
    crop_wrist: bool = True,
) -> jnp.ndarray:
    """(..., V, R, R, 3) uint8 camera frames -> what the policy sees, (..., V, S, S, 3), on
    the device (view 0 the external camera, view 1 the wrist camera).

    Flip first (the reference flips in its environment wrapper), then the centre crop and
    a bicubic resize to S (``size``; None = R, the frames' own side) with the training
    pipeline's kernel (TensorFlow's half-pixel ``ResizeBicubic`` taps,
    :func:`gam_jax.data.augment_np.bicubic_taps`, and its uint8 rounding), so a policy sees
    live frames as it saw evaluation-mode training frames. Frames rendered at the
    demonstrations' side R and resized here are the training frames' image formation
    (``augment_np.prepare_rgb``: crop, then resize when the side differs); frames rendered
    at S directly are not (no downsampling filter: sharper, aliased edges).
    ``crop_wrist`` False crops view 0 alone (the other views are only resized), as the
    training pipeline crops the external view only by default. ``crop_area``, ``flip``,
    ``size`` and ``crop_wrist`` are static (Python values).
    """
    if not crop_wrist and crop_area < 1.0 and images.ndim >= 4 and images.shape[-4] > 1:
        from gam_jax.data.augment import EXTERNAL  # the one view the pipeline crops

        views = [
            policy_images(images[..., v : v + 1, :, :, :], 1.0, flip, size)
            if v != EXTERNAL
            else policy_images(images[..., v : v + 1, :, :, :], crop_area, flip, size)
            for v in range(images.shape[-4])
        ]
        return jnp.concatenate(views, axis=-4)
    if flip in ("vertical", "rotate180"):
        images = images[..., ::-1, :, :]
    if flip in ("horizontal", "rotate180"):
        images = images[..., :, ::-1, :]
    side_in = images.shape[-2]
    size = side_in if size is None else int(size)
    if crop_area >= 1.0 and size == side_in:
        return images
    from gam_jax.data import augment_np

    top, side = crop_window(side_in, crop_area)
    x = images[..., top : top + side, top : top + side, :]
    if side == size:  # as prepare_rgb: no resize at the same side
        return x
    idx, w = augment_np.bicubic_taps(side, size)  # (S, 4) numpy: constants of the trace
    x = _taps(x, idx, w, axis=-3)  # rows
    x = _taps(x, idx, w, axis=-2)  # columns
    return (jnp.clip(x, 0.0, 255.0) + np.float32(0.5)).astype(jnp.uint8)


def _taps(x: jnp.ndarray, idx: np.ndarray, w: np.ndarray, axis: int) -> jnp.ndarray:
    """``out[o] = sum_k x[idx[o, k]] * w[o, k]`` along ``axis``, in tap order (float32)."""
    shape = [1] * x.ndim
    shape[axis] = idx.shape[0]
    out = None
    for k in range(idx.shape[1]):
        term = jnp.take(x, jnp.asarray(idx[:, k]), axis=axis).astype(jnp.float32)
        term = term * jnp.asarray(w[:, k]).reshape(shape)
        out = term if out is None else out + term
    return out
