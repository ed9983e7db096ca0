"""Host-side checks of rollout observations; errors name the field and the environment.

An observation is a dict of numpy arrays for N environments:

* ``images``: (N, V, S, S, 3) uint8, view 0 external, view 1 wrist;
* ``proprio``: (N, P) float, raw units (eef position, axis-angle, gripper width);
* ``view_mask`` (optional): (N, V) bool, False for a missing camera (zero image).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import numpy as np


class ObservationError(ValueError):
    """An observation field has the wrong shape, dtype or values."""


def _envs(bad: np.ndarray, limit: int = 8) -> str:
    idx = np.flatnonzero(bad)
    more = f" (+{len(idx) - limit} more)" if len(idx) > limit else ""
    return ", ".join(str(i) for i in idx[:limit]) + more


def validate_observation(
    obs: Mapping[str, Any],
    *,
    num_envs: int,
    views: int,
    image_size: int,
    proprio_dim: int,
    max_abs_proprio: float = 1e3,
) -> dict[str, np.ndarray]:
    """Checks ``obs`` and returns it as numpy arrays (view_mask filled in if absent;
    ``images`` stays a ``jax.Array`` when given as one).

    Raises:
      ObservationError naming the key, and for value problems the environment
      indices (and dims) at fault.
    """
    if not isinstance(obs, Mapping):
        raise ObservationError(f"observation must be a dict, got {type(obs).__name__}")
    for key in ("images", "proprio"):
        if key not in obs:
            raise ObservationError(f"observation is missing {key!r} (keys: {sorted(obs)})")
    unknown = sorted(set(obs) - {"images", "proprio", "view_mask"})
    if unknown:
        raise ObservationError(
            f"observation has unknown keys {unknown}; expected images, proprio, view_mask"
        )

    images = obs["images"]
    if not isinstance(images, jax.Array):
        images = np.asarray(images)
    # A device array stays on the device: its shape and dtype are all there is to check
    # (any uint8 value is a valid pixel), and pulling it to the host and back would cost a
    # round trip of every frame per policy call (gam_jax.sim.evaluator passes device arrays).
    want = (num_envs, views, image_size, image_size, 3)
    if images.shape != want:
        raise ObservationError(f"observation['images'] has shape {images.shape}, expected {want}")
    if images.dtype != np.uint8:
        raise ObservationError(
            f"observation['images'] has dtype {images.dtype}, expected uint8 (0..255)"
        )

    proprio = np.asarray(obs["proprio"])
    if proprio.shape != (num_envs, proprio_dim):
        raise ObservationError(
            f"observation['proprio'] has shape {proprio.shape}, expected {(num_envs, proprio_dim)}"
        )
    if not np.issubdtype(proprio.dtype, np.floating):
        raise ObservationError(f"observation['proprio'] has dtype {proprio.dtype}, expected float")
    nonfinite = ~np.isfinite(proprio)
    if nonfinite.any():
        env = int(np.flatnonzero(nonfinite.any(axis=1))[0])
        raise ObservationError(
            f"observation['proprio'] has NaN/inf in env(s) {_envs(nonfinite.any(axis=1))}; "
            f"env {env}: dims {np.flatnonzero(nonfinite[env]).tolist()} = {proprio[env].tolist()}"
        )
    too_big = np.abs(proprio) > max_abs_proprio
    if too_big.any():
        env = int(np.flatnonzero(too_big.any(axis=1))[0])
        raise ObservationError(
            f"observation['proprio'] exceeds |x| <= {max_abs_proprio} in env(s) "
            f"{_envs(too_big.any(axis=1))}; env {env}: {proprio[env].tolist()} "
            "(raw units expected: metres, radians, gripper width)"
        )

    if "view_mask" in obs and obs["view_mask"] is not None:
        view_mask = np.asarray(obs["view_mask"])
        if view_mask.shape != (num_envs, views):
            raise ObservationError(
                f"observation['view_mask'] has shape {view_mask.shape}, expected {(num_envs, views)}"
            )
        if view_mask.dtype != np.bool_:
            raise ObservationError(
                f"observation['view_mask'] has dtype {view_mask.dtype}, expected bool"
            )
        none = ~view_mask.any(axis=1)
        if none.any():
            raise ObservationError(
                f"observation['view_mask'] has no valid view in env(s) {_envs(none)}"
            )
    else:
        view_mask = np.ones((num_envs, views), bool)
    return {
        "images": images,
        "proprio": proprio.astype(np.float32),
        "view_mask": view_mask,
    }
