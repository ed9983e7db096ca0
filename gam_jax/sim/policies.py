"""Policy adapters for the evaluator.

The evaluator calls an observation policy once per action chunk for all environments:
``reset(instructions)`` at the start of a batch of episodes, then ``act(obs)`` returning
``(N, C, 7)`` actions in the environment's units (``[-1, 1]``, scaled by
:class:`~gam_jax.sim.controller.ControlConfig`; gripper > 0.5 closes). ``obs`` holds
numpy arrays ``images`` (N, V, S, S, 3) uint8, ``proprio`` (N, 7), ``intrinsics``,
``extrinsics`` and the list ``instruction`` (N strings). An adapter with ``device_arrays =
True`` (:class:`GAMPolicy`) gets them as ``jax.Array`` on the simulator's device instead.

* :class:`FunctionPolicy` wraps any ``fn(obs) -> (N, C, 7)``; ``units="physical"`` takes
  actions in metres / radians (the datasets' units) instead.
* :class:`GAMPolicy` wraps :class:`gam_jax.policy.Policy` (batched ``reset`` / ``act``
  returning denormalised actions in the training data's units: metres, radians,
  gripper 1 = close / 0 = open).
* :class:`RandomPolicy`: uniform actions from a seeded generator.
* :class:`ExpertPolicy`: the scripted experts, run closed loop on privileged state inside
  the jitted rollout (not through ``act``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from gam_jax.sim.controller import ControlConfig

Obs = dict[str, Any]


def to_env_units(actions: np.ndarray, control: ControlConfig) -> np.ndarray:
    """(..., 7) metres / radians / gripper -> the environment's [-1, 1] action units."""
    a = np.array(actions, np.float32, copy=True)
    a[..., :3] /= control.pos_scale
    a[..., 3:6] /= control.rot_scale
    return a


def to_physical_units(actions: np.ndarray, control: ControlConfig) -> np.ndarray:
    """Inverse of :func:`to_env_units`."""
    a = np.array(actions, np.float32, copy=True)
    a[..., :3] *= control.pos_scale
    a[..., 3:6] *= control.rot_scale
    return a


class FunctionPolicy:
    """Any function ``obs -> (N, C, 7)`` as a policy.

    Args:
      fn: called with the observation dict (``obs["instruction"]`` is the list of
        instructions given at the last reset).
      units: ``"env"`` ([-1, 1]) or ``"physical"`` (metres / radians).
      control: the environment's control config (for ``units="physical"``).
      name: shown in reports.
    """

    def __init__(
        self,
        fn: Callable[[Obs], Any],
        units: str = "env",
        control: ControlConfig | None = None,
        name: str = "function",
    ):
        if units not in ("env", "physical"):
            raise ValueError(f"FunctionPolicy.units must be 'env' or 'physical', got {units!r}")
        self.fn, self.units, self.name = fn, units, name
        self.control = control or ControlConfig()
        self.instructions: list[str] = []

    def reset(self, instructions: Sequence[str]) -> None:
        self.instructions = list(instructions)

    def act(self, obs: Obs) -> np.ndarray:
        out = np.asarray(self.fn({**obs, "instruction": self.instructions}))
        if self.units == "physical" and out.ndim == 3 and out.shape[-1] == 7:
            out = to_env_units(out, self.control)
        return out


class GAMPolicy:
    """Adapter for :class:`gam_jax.policy.Policy` (its ``num_envs`` must equal the
    evaluator's). Passes the two camera views and proprio; converts the denormalised
    actions (metres, radians, gripper 1 = close) to environment units."""

    # The evaluator hands over its observation as device arrays: the frames go from the
    # renderer into the policy's jitted step without visiting the host.
    device_arrays = True

    def __init__(self, policy, control: ControlConfig | None = None, name: str = "gam"):
        self.policy, self.name = policy, name
        self.control = control or ControlConfig()
        self.num_envs = getattr(policy, "num_envs", None)

    def reset(self, instructions: Sequence[str]) -> None:
        if self.num_envs is not None and len(instructions) != self.num_envs:
            raise ValueError(
                f"GAMPolicy: the policy steps {self.num_envs} environments, the evaluator "
                f"{len(instructions)}; build the Policy with num_envs={len(instructions)}"
            )
        self.policy.reset(list(instructions))

    # The pure step of the evaluator's compiled window (EvalConfig.window): params go in
    # as an argument (not baked into the program as constants), the Policy's rollout state
    # is the carry. The normalisations run in float32 on the device (act(): float64 on the
    # host), so the two paths agree to float32 rounding, not bit for bit.
    def jax_params(self):
        return self.policy.params

    def jax_carry(self):
        p = self.policy
        if p._state is None:
            raise RuntimeError("GAMPolicy: reset() before the evaluator's window")
        if p.policy_config.prev_action == "executed":
            raise ValueError(
                "EvalConfig.window needs PolicyConfig.prev_action='predicted' (the executed "
                "actions are reported from the host after every act()); use window=0"
            )
        return p._state

    def jax_step(self, params, carry, obs):
        import jax.numpy as jnp

        from gam_jax.policy import step as policy_step  # the function (package export)

        p, g = self.policy, self.policy.config
        proprio = obs["proprio"].astype(jnp.float32)
        if p.proprio_stats is not None:
            scale, offset = (jnp.asarray(x, jnp.float32) for x in p.proprio_stats.affine())
            proprio = proprio * scale + offset
        n = proprio.shape[0]
        view = jnp.ones((n, g.views), bool)
        norm, carry = policy_step(
            p.model, params, carry, obs["images"], proprio, view, decode_horizon=p.decode_horizon
        )
        scale, offset = (jnp.asarray(x, jnp.float32) for x in p.action_stats.affine())
        a = (norm - offset) / scale
        units = jnp.asarray(
            [self.control.pos_scale] * 3 + [self.control.rot_scale] * 3 + [1.0], jnp.float32
        )
        return a / units, carry

    def jax_set_carry(self, carry) -> None:
        self.policy._state = carry

    def act(self, obs: Obs) -> np.ndarray:
        proprio = np.asarray(obs["proprio"])  # (N, 7): checked on the host by the Policy
        out = np.asarray(self.policy.act({"images": obs["images"], "proprio": proprio}))
        if out.ndim == 3 and out.shape[-1] == 7:
            out = to_env_units(out, self.control)
        return out


class JaxFunctionPolicy:
    """A pure JAX function ``obs -> (N, C, 7)`` (environment units) as a policy.

    ``fn`` sees the observation as device arrays (``images``, ``depth``, ``proprio``,
    ``intrinsics``, ``extrinsics``; no instructions) and must be traceable: the evaluator
    can then run a window of chunks, policy calls included, as one compiled loop
    (``EvalConfig.window``). ``act`` is the same function jitted, for the per-chunk path.
    """

    device_arrays = True

    def __init__(self, fn: Callable[[Obs], Any], name: str = "jax_function"):
        import jax

        self.fn, self.name = fn, name
        self._act = jax.jit(fn)

    def reset(self, instructions: Sequence[str]) -> None:  # noqa: D102 - no state
        pass

    def act(self, obs: Obs):
        return self._act({k: v for k, v in obs.items() if k != "instruction"})

    # The pure step the evaluator's compiled window calls (see GAMPolicy for one with state).
    def jax_params(self):
        return None

    def jax_carry(self):
        return None

    def jax_step(self, params, carry, obs):
        del params
        return self.fn(obs), carry

    def jax_set_carry(self, carry) -> None:
        pass


class RandomPolicy:
    """Uniform actions in [-1, 1] (the gripper too), reproducible from ``seed``."""

    name = "random"

    def __init__(self, chunk: int = 8, seed: int = 0):
        self.chunk = chunk
        self.rng = np.random.default_rng(seed)
        self.num_envs = 0

    def reset(self, instructions: Sequence[str]) -> None:
        self.num_envs = len(instructions)

    def act(self, obs: Obs) -> np.ndarray:
        n = obs["proprio"].shape[0]
        return self.rng.uniform(-1.0, 1.0, (n, self.chunk, 7)).astype(np.float32)


def execution_noise(action_noise: float, noise_hold: int) -> tuple[float, int]:
    """The experts' execution noise as an episode's content sees it: ``(std, hold)``, and
    ``(0.0, 1)`` for any clean setting (the hold means nothing without noise). Records of
    it are compared in this form (a demonstration set reused or resumed)."""
    std = float(action_noise)
    return (std, int(noise_hold)) if std > 0 else (0.0, 1)


class ExpertPolicy:
    """Marker for the scripted experts (closed loop on privileged state, per control
    step, inside the jitted rollout): the upper bound of the suite.

    ``action_noise`` > 0 executes every action with Gaussian noise of that standard
    deviation (action units, motion dimensions; one draw held for ``noise_hold`` steps;
    :meth:`gam_jax.sim.env.BatchedEnv.run_expert`): how far an expert's success survives
    execution errors of a given size, e.g. before writing noise-injected demonstrations.
    """

    name = "expert"

    def __init__(self, action_noise: float = 0.0, noise_hold: int = 1):
        if not action_noise >= 0:
            raise ValueError(f"expert action_noise must be >= 0, got {action_noise}")
        if int(noise_hold) < 1:
            raise ValueError(f"expert noise_hold must be >= 1, got {noise_hold}")
        self.action_noise = float(action_noise)
        self.noise_hold = int(noise_hold)

    def reset(self, instructions: Sequence[str]) -> None:  # noqa: D102 - nothing to reset
        pass

    def act(self, obs: Obs) -> np.ndarray:
        raise RuntimeError("ExpertPolicy runs inside the environment (BatchedEnv.run_expert)")


def check_actions(
    actions: Any, num_envs: int, active: np.ndarray, task_names: Sequence[str]
) -> np.ndarray:
    """Validates a policy's output: (N, C, 7) finite for every active environment.

    Returns float32 actions; raises ValueError naming the shape, or the environments
    (and their tasks) with NaN/inf actions.
    """
    a = np.asarray(actions)
    if a.ndim != 3 or a.shape[0] != num_envs or a.shape[2] != 7 or a.shape[1] < 1:
        raise ValueError(
            f"policy returned actions of shape {a.shape}; expected (N, C, 7) with "
            f"N = {num_envs} environments and C >= 1"
        )
    if not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"policy returned actions of dtype {a.dtype}; expected float")
    a = a.astype(np.float32)
    bad = ~np.isfinite(a).all(axis=(1, 2)) & active
    if bad.any():
        envs = np.flatnonzero(bad)
        e = int(envs[0])
        step, dim = np.argwhere(~np.isfinite(a[e]))[0]
        raise ValueError(
            f"policy returned NaN/inf actions for environment(s) {envs[:8].tolist()}"
            f"{' ...' if len(envs) > 8 else ''}; env {e} ({task_names[e]}) first at chunk "
            f"step {int(step)}, dim {int(dim)}"
        )
    return a
