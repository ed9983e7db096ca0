"""A PyTorch runtime of the GAM rollout: torch and numpy only, no JAX, no gam_jax.

Reads a directory written by ``launch/export.py CHECKPOINT --format torch --out DIR``
(``model.safetensors``, ``config.json``, ``normalization.json``; the directory also
carries a copy of this package as ``gam_torch/``)::

    import sys; sys.path.insert(0, "DIR")       # or: from gam_jax.export import torch_runtime
    import gam_torch

    policy = gam_torch.load("DIR", num_envs=8, device="cuda")  # files checked: manifest.json
    policy.reset(t5_states, t5_mask)             # (8, L, E) float, (8, L) bool
    chunk = policy.act(images, proprio)          # (8, V, S, S, 3) uint8, (8, P) -> (8, C, A)
    depth, conf = policy.depth()                 # (8, V, S, S) predicted next-frame depth

The modules mirror gam_jax's math (see each file's docstring); the parity tests in
``tests/export/`` hold actions and depth to gam_jax's ``Policy`` within 1e-4 (fp32).
Only relative imports are used, so the package also works as a copied folder.
"""

from .config import DA3Spec, ModelSpec, PredictorSpec
from .model import GAM, load_model, load_weights
from .normalization import Normalizer
from .policy import ObservationError, TorchPolicy, load

__all__ = [
    "GAM",
    "DA3Spec",
    "ModelSpec",
    "Normalizer",
    "ObservationError",
    "PredictorSpec",
    "TorchPolicy",
    "load",
    "load_model",
    "load_weights",
]
