"""GAM rollouts: a batched Policy (reset / act) over one jitted step with KV caching,
observation validation and action denormalisation (:mod:`gam_jax.policy.policy`), and
policy checkpoints (:mod:`gam_jax.policy.checkpoint`: ``save_policy`` / ``load_policy``).
"""

from gam_jax.policy.checkpoint import load_policy, save_policy, text_encoder_from
from gam_jax.policy.normalization import NormStats
from gam_jax.policy.policy import Policy, PolicyConfig
from gam_jax.policy.step import init_state, language_state, step
from gam_jax.policy.validation import ObservationError, validate_observation

__all__ = [
    "NormStats",
    "ObservationError",
    "Policy",
    "PolicyConfig",
    "init_state",
    "language_state",
    "load_policy",
    "save_policy",
    "step",
    "text_encoder_from",
    "validate_observation",
]
