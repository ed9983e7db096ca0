"""Action / proprio normalisation statistics: shared by data, weights, train and policy.

Same arithmetic as the reference ``ActionNormalizer`` / ``StateNormalizer``:

* ``q01_q99``: ``x -> 2 (x - q01) / (q99 - q01 + eps) - 1`` (no clipping), inverse
  ``y -> (y + 1) / 2 (q99 - q01 + eps) + q01``;
* ``mean_std``: ``x -> (x - mean) / (std + eps)``;

only on dims where ``mask`` is True and the range (or std) is at least 1e-6; other dims
pass through (the action gripper stays raw). Host-side numpy; round-trips through plain
dicts (:meth:`NormStats.to_dict`) so it is saved as JSON next to every checkpoint.

A bottom-layer module (beside :mod:`gam_jax.batch`, numpy only): the importers in
``gam_jax.weights`` and the trainer use it without importing ``gam_jax.policy``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

CONSTANT = 1e-6
MODES = ("q01_q99", "mean_std")
# The canonical sample's convention (gam_jax.batch): action dims 0..5 normalised, the
# gripper raw; all proprio dims normalised. The data area's statistics use the same.
ACTION_NORM_DIMS = (True,) * 6 + (False,)
PROPRIO_NORM_DIMS = (True,) * 7
DATASET_EPS = 1e-8


def _vec(x, name: str, dim: int | None = None) -> np.ndarray:
    a = np.asarray(x, np.float32).reshape(-1)
    if dim is not None and a.shape != (dim,):
        raise ValueError(f"NormStats.{name} must have {dim} entries, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"NormStats.{name} has non-finite values: {a.tolist()}")
    return a


@dataclasses.dataclass(frozen=True)
class NormStats:
    """Per-dim statistics of one quantity (actions or proprio), arrays of shape (D,)."""

    q01: np.ndarray
    q99: np.ndarray
    mask: np.ndarray
    mode: str = "q01_q99"
    mean: np.ndarray | None = None
    std: np.ndarray | None = None
    eps: float = 1e-8

    def __post_init__(self):
        q01 = _vec(self.q01, "q01")
        d = q01.shape[0]
        object.__setattr__(self, "q01", q01)
        object.__setattr__(self, "q99", _vec(self.q99, "q99", d))
        mask = np.asarray(self.mask, bool).reshape(-1)
        if mask.shape != (d,):
            raise ValueError(f"NormStats.mask must have {d} entries, got shape {mask.shape}")
        object.__setattr__(self, "mask", mask)
        if self.mode not in MODES:
            raise ValueError(f"NormStats.mode must be one of {MODES}, got {self.mode!r}")
        for f in ("mean", "std"):
            if getattr(self, f) is not None:
                object.__setattr__(self, f, _vec(getattr(self, f), f, d))
        if self.mode == "mean_std" and (self.mean is None or self.std is None):
            raise ValueError("NormStats.mode 'mean_std' needs mean and std")
        if self.eps < 0:
            raise ValueError(f"NormStats.eps must be >= 0, got {self.eps!r}")

    @property
    def dim(self) -> int:
        return self.q01.shape[0]

    def affine(self) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) float64 with ``normalised = raw * scale + offset``."""
        if self.mode == "mean_std":
            mean, std = self.mean.astype(np.float64), self.std.astype(np.float64)
            on = self.mask & (np.abs(std) >= CONSTANT)
            scale = np.where(on, 1.0 / (std + self.eps), 1.0)
            return scale, np.where(on, -mean * scale, 0.0)
        q01, q99 = self.q01.astype(np.float64), self.q99.astype(np.float64)
        on = self.mask & (np.abs(q99 - q01) >= CONSTANT)
        scale = np.where(on, 2.0 / (q99 - q01 + self.eps), 1.0)
        return scale, np.where(on, -2.0 * q01 / (q99 - q01 + self.eps) - 1.0, 0.0)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """(..., D) raw -> normalised float32."""
        scale, offset = self.affine()
        return (np.asarray(x, np.float64) * scale + offset).astype(np.float32)

    def denormalize(self, y: np.ndarray) -> np.ndarray:
        """(..., D) normalised -> raw float32 (inverse of :meth:`normalize`)."""
        scale, offset = self.affine()
        return ((np.asarray(y, np.float64) - offset) / scale).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        d = {
            "q01": self.q01.tolist(),
            "q99": self.q99.tolist(),
            "mask": self.mask.tolist(),
            "mode": self.mode,
            "eps": self.eps,
        }
        if self.mean is not None:
            d["mean"], d["std"] = self.mean.tolist(), self.std.tolist()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NormStats:
        try:
            return cls(
                q01=d["q01"],
                q99=d["q99"],
                mask=d["mask"],
                mode=d.get("mode", "q01_q99"),
                mean=d.get("mean"),
                std=d.get("std"),
                eps=float(d.get("eps", 1e-8)),
            )
        except KeyError as e:
            raise ValueError(f"normalisation stats dict misses {e}; keys {sorted(d)}") from None

    @classmethod
    def identity(cls, dim: int) -> NormStats:
        """Stats that leave every dim unchanged."""
        return cls(np.zeros(dim), np.ones(dim), np.zeros(dim, bool))

    @classmethod
    def from_dataset_stats(cls, stats: Any, kind: str) -> NormStats:
        """From a :class:`gam_jax.data.stats.DatasetStats`; ``kind`` "action" or "proprio".

        Read by attribute (``stats.action.q01`` ...), so this module needs no import of
        the data area.
        """
        if kind not in ("action", "proprio"):
            raise ValueError(f"kind must be 'action' or 'proprio', got {kind!r}")
        s = stats.action if kind == "action" else stats.proprio
        dims = ACTION_NORM_DIMS if kind == "action" else PROPRIO_NORM_DIMS
        return cls(s.q01, s.q99, np.asarray(dims), mean=s.mean, std=s.std, eps=DATASET_EPS)
