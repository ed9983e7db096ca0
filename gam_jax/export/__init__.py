"""Export GAM checkpoints to PyTorch, and import exports back (``launch/export.py``).

Formats: ``da3`` (the DA3 network in the hub layout, for ``depth_anything_3``),
``gam-reference`` (the reference GAM's training-checkpoint ``.pt``) and ``torch``
(weights + config for :mod:`gam_jax.export.torch_runtime`, a PyTorch runtime of the
rollout that needs neither JAX nor gam_jax). See :mod:`gam_jax.export.api`.

Importing this package loads neither JAX nor torch; ``export`` / ``load_export`` load
what they need when called (the runtime subpackage imports torch only).
"""

__all__ = ["FORMATS", "export", "load_export", "read_checkpoint"]


def __getattr__(name):
    if name in ("FORMATS", "export", "load_export"):
        from gam_jax.export import api

        return getattr(api, name)
    if name == "read_checkpoint":
        from gam_jax.export.source import read_checkpoint

        return read_checkpoint
    raise AttributeError(f"module 'gam_jax.export' has no attribute {name!r}")
