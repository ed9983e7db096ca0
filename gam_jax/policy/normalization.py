"""Re-export: :class:`NormStats` lives in :mod:`gam_jax.normalization` (a bottom layer)."""

from gam_jax.normalization import CONSTANT, MODES, NormStats

__all__ = ["CONSTANT", "MODES", "NormStats"]
