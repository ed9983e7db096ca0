"""Action / proprio normalisation of an exported policy (``normalization.json``).

The arithmetic of gam_jax's ``NormStats`` (and the reference normalisers), in float64 on
the host: ``q01_q99`` maps ``x -> 2 (x - q01) / (q99 - q01 + eps) - 1``, ``mean_std``
maps ``x -> (x - mean) / (std + eps)``; only on dims where ``mask`` is True and the
range (std) is at least 1e-6, other dims pass through.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

CONSTANT = 1e-6


@dataclasses.dataclass(frozen=True)
class Normalizer:
    """``normalised = raw * scale + offset`` per dim; arrays (D,) float64."""

    scale: np.ndarray
    offset: np.ndarray

    @property
    def dim(self) -> int:
        return self.scale.shape[0]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "stats") -> Normalizer:
        """From ``NormStats.to_dict()``: q01, q99, mask, mode, eps [, mean, std]."""
        try:
            mode = d.get("mode", "q01_q99")
            eps = float(d.get("eps", 1e-8))
            mask = np.asarray(d["mask"], bool)
            if mode == "mean_std":
                mean = np.asarray(d["mean"], np.float32).astype(np.float64)
                std = np.asarray(d["std"], np.float32).astype(np.float64)
                on = mask & (np.abs(std) >= CONSTANT)
                scale = np.where(on, 1.0 / (std + eps), 1.0)
                return cls(scale, np.where(on, -mean * scale, 0.0))
            if mode != "q01_q99":
                raise ValueError(f"{where}: unknown mode {mode!r} (q01_q99 or mean_std)")
            q01 = np.asarray(d["q01"], np.float32).astype(np.float64)
            q99 = np.asarray(d["q99"], np.float32).astype(np.float64)
        except KeyError as e:
            raise ValueError(f"{where}: missing {e} (keys: {sorted(d)})") from None
        if not (q01.shape == q99.shape == mask.shape) or q01.ndim != 1:
            raise ValueError(f"{where}: q01 {q01.shape}, q99 {q99.shape}, mask {mask.shape}")
        on = mask & (np.abs(q99 - q01) >= CONSTANT)
        span = q99 - q01 + eps
        return cls(np.where(on, 2.0 / span, 1.0), np.where(on, -2.0 * q01 / span - 1.0, 0.0))

    def normalize(self, x) -> np.ndarray:
        """(..., D) raw -> normalised float32."""
        return (np.asarray(x, np.float64) * self.scale + self.offset).astype(np.float32)

    def denormalize(self, y) -> np.ndarray:
        """(..., D) normalised -> raw float32."""
        return ((np.asarray(y, np.float64) - self.offset) / self.scale).astype(np.float32)
