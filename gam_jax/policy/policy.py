"""The rollout policy: ``reset(instruction)``, then ``act(observation)`` each control step.

Example::

    from gam_jax.policy import Policy, PolicyConfig

    policy = Policy(cfg, params, action_stats, proprio_stats, language_encoder=text_encoder,
                    policy_config=PolicyConfig(num_envs=64))
    policy.reset("put the bowl on the plate")      # or one instruction per env
    for _ in range(steps):
        chunk = policy.act(obs)                    # (64, C, 7) raw actions, run open-loop
        obs = env.step(chunk)
        policy.observe_executed(chunk)             # what actually ran (optional)

``act`` validates the observation (errors name the field and the environment),
normalises proprio with the stats stored beside the params, runs the jitted
:func:`gam_jax.policy.step.step` (language K/V cached per episode, per-step K/V while
the window fills), and denormalises the refine-path chunk of the newest step.

Four :class:`PolicyConfig` options reproduce the reference evaluator's rollout where it
differs from ours (they coincide under the released protocol, history 1):
``prompt_normalization``, ``deep_causal_mask``, ``prev_action`` and ``decode_horizon``;
``PolicyConfig(**REFERENCE_ROLLOUT)`` sets all four. ``docs/policy.md`` says which is
which and why the defaults.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gam_jax.models.gam import GAM, GAMConfig
from gam_jax.policy import step as step_lib
from gam_jax.policy.normalization import NormStats
from gam_jax.policy.validation import validate_observation

LanguageEncoder = Callable[[Sequence[str]], tuple[np.ndarray, np.ndarray]]

PROMPT_NORMALIZATIONS = ("none", "reference")
PREV_ACTIONS = ("predicted", "executed")
# The reference evaluator's rollout (eval_libero_unified.py defaults, deep pass as called
# there); ours differs from it in each of these when H > 1.
REFERENCE_ROLLOUT = {
    "prompt_normalization": "reference",
    "deep_causal_mask": False,
    "prev_action": "executed",
    "decode_horizon": "full",
}
# What the reference sends to T5 when its LIBERO prompt normalisation leaves nothing.
EMPTY_PROMPT = "perform the task"
_SCENE_PREFIX = re.compile(r"([A-Z]+_)+SCENE[0-9]+_")
_NOT_ALNUM = re.compile(r"[^0-9A-Za-z]+")


def reference_prompt(text: str) -> str:
    """The reference evaluator's LIBERO prompt normalisation (its default).

    Strips surrounding whitespace, then a ``_demo`` suffix and a LIBERO scene prefix
    (upper-case words and ``SCENE<k>``, e.g. ``LIVING_ROOM_SCENE2_``, matched before
    lower-casing), turns every run of characters other than ASCII letters and digits
    (underscores, punctuation, accented letters) into one space, lower-cases and trims.
    An empty result becomes ``"perform the task"``.
    """
    s = str(text or "").strip()
    s = s.removesuffix("_demo")
    m = _SCENE_PREFIX.match(s)
    if m:
        s = s[m.end() :]
    s = _NOT_ALNUM.sub(" ", s).lower()
    return " ".join(s.split()) or EMPTY_PROMPT


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Rollout settings.

    Attributes:
      num_envs: N, environments stepped together.
      history: context window H; None = the model config's ``history``.
      max_abs_proprio: observations with a larger |proprio| entry are rejected.
      prompt_normalization: ``"none"`` (ours): instructions go to T5 as given, as the
        training pipeline gives them; ``"reference"``: :func:`reference_prompt` first
        (lower-cased, punctuation stripped; for checkpoints trained on such strings).
      deep_causal_mask: step-causal global attention in the deep blocks at rollout;
        None (ours) = the model config's ``deep_causal_mask`` (the paper's, True in the
        presets); False = the reference evaluator, which never passes the mask.
      prev_action: the previous-action chunk of the next step: ``"predicted"`` (ours) =
        the chunk this step predicted; ``"executed"`` (reference) = the last C actions
        reported through :meth:`Policy.observe_executed`, re-normalised.
      decode_horizon: steps the deep pass decodes: None (ours) = the context window;
        ``"full"`` (reference default) = the model config's ``history`` (the training H);
        an int D. When D exceeds the window, the window is extended autoregressively by
        imagined steps (predicted tokens, proprio and action) before the deep pass; the
        action is still read at the newest observed step. Changes the output only when
        the deep pass is not step-causal.
    """

    num_envs: int = 1
    history: int | None = None
    max_abs_proprio: float = 1e3
    prompt_normalization: str = "none"
    deep_causal_mask: bool | None = None
    prev_action: str = "predicted"
    decode_horizon: int | str | None = None

    def __post_init__(self):
        if not isinstance(self.num_envs, int) or self.num_envs <= 0:
            raise ValueError(f"PolicyConfig.num_envs must be a positive int, got {self.num_envs!r}")
        if self.history is not None and (not isinstance(self.history, int) or self.history <= 0):
            raise ValueError(f"PolicyConfig.history must be a positive int, got {self.history!r}")
        if self.max_abs_proprio <= 0:
            raise ValueError(
                f"PolicyConfig.max_abs_proprio must be > 0, got {self.max_abs_proprio!r}"
            )
        if self.prompt_normalization not in PROMPT_NORMALIZATIONS:
            raise ValueError(
                f"PolicyConfig.prompt_normalization must be one of {PROMPT_NORMALIZATIONS}, "
                f"got {self.prompt_normalization!r}"
            )
        if not (self.deep_causal_mask is None or isinstance(self.deep_causal_mask, bool)):
            raise ValueError(
                "PolicyConfig.deep_causal_mask must be None (the model config's), True or "
                f"False, got {self.deep_causal_mask!r}"
            )
        if self.prev_action not in PREV_ACTIONS:
            raise ValueError(
                f"PolicyConfig.prev_action must be one of {PREV_ACTIONS}, got {self.prev_action!r}"
            )
        d = self.decode_horizon
        if not (
            d is None or d == "full" or (isinstance(d, int) and not isinstance(d, bool) and d > 0)
        ):
            raise ValueError(
                f"PolicyConfig.decode_horizon must be None, 'full' or a positive int, got {d!r}"
            )


# Shared by every Policy: policies of equal model configs (hashable frozen dataclasses)
# reuse one compilation.
_language_jit = jax.jit(step_lib.language_state, static_argnums=0)
_init_jit = jax.jit(step_lib.init_state, static_argnums=(0, 2, 3))
# The state is donated: the new state reuses its buffers (at 500 worlds of GAM-Giant the
# state is 16.5 GiB, which would otherwise be held twice during a step). A caller that
# keeps an old state after a step must copy it first.
_step_jit = jax.jit(
    step_lib.step,
    static_argnums=0,
    static_argnames=("decode_horizon", "phase"),
    donate_argnames=("state",),
)


class Policy:
    """A GAM policy over N environments.

    Args:
      config: the model config.
      params: GAM params.
      action_stats, proprio_stats: normalisation of the training data (saved with the
        params); proprio None = already-normalised proprio is passed in.
      language_encoder: ``texts -> (emb (n, L, E), mask (n, L))``, e.g.
        :class:`gam_jax.models.t5.TextEncoder`; needed when the model uses language.
      policy_config: :class:`PolicyConfig`.
    """

    def __init__(
        self,
        config: GAMConfig,
        params: dict,
        action_stats: NormStats,
        proprio_stats: NormStats | None = None,
        *,
        language_encoder: LanguageEncoder | None = None,
        policy_config: PolicyConfig | None = None,
    ):
        self.config = config
        self.params = params
        self.policy_config = pc = policy_config or PolicyConfig()
        causal = config.deep_causal_mask if pc.deep_causal_mask is None else pc.deep_causal_mask
        # The rollout model: the deep-pass mask is a rollout choice; params are unchanged.
        self.model = GAM(config.replace(deep_causal_mask=causal))
        self.num_envs = pc.num_envs
        self.history = pc.history or config.history
        self.decode_horizon = config.history if pc.decode_horizon == "full" else pc.decode_horizon
        if action_stats.dim != config.action_dim:
            raise ValueError(
                f"action_stats have {action_stats.dim} dims, the model acts in {config.action_dim}"
            )
        if proprio_stats is not None and proprio_stats.dim != config.proprio_dim:
            raise ValueError(
                f"proprio_stats have {proprio_stats.dim} dims, expected {config.proprio_dim}"
            )
        self.action_stats = action_stats
        self.proprio_stats = proprio_stats
        if config.predictor.use_language and language_encoder is None:
            raise ValueError("the model uses language: pass language_encoder")
        self.language_encoder = language_encoder
        # (params, state, images, proprio, view) -> (actions, state): the compiled steps,
        # one per phase (step_lib.step): the host counts the steps, so neither program
        # waits mid-step for a device-side ``t < H``. ``_step`` is the steady state.
        self._steps = {
            ph: functools.partial(
                _step_jit, self.model, decode_horizon=self.decode_horizon, phase=ph
            )
            for ph in ("grow", "slide")
        }
        self._step = self._steps["slide"]
        self._t = 0  # steps since the reset, on the host
        self._state = None
        self._executed = None  # (N, C, A) normalised: the last C executed actions
        self._awaiting_executed = False
        self.prompts: list[str] | None = None
        self.last_actions_normalized: np.ndarray | None = None
        # The camera side the training frames were rendered at before the data pipeline
        # resized them to config.image_size (a policy directory's ``render_size``); None =
        # config.image_size. Evaluators render at it and resize (gam_jax.sim.protocol).
        self.render_size: int | None = None
        # (area, wrist) of the training frames' crop (a policy directory's ``train_crop``):
        # evaluators centre-crop as much so the field of view matches; None = not recorded.
        self.train_crop: tuple[float, bool] | None = None

    def with_options(self, **changes) -> Policy:
        """The same model, params and stats with ``PolicyConfig`` fields changed, e.g.
        ``load_policy(path).with_options(**REFERENCE_ROLLOUT)``."""
        out = Policy(
            self.config,
            self.params,
            self.action_stats,
            self.proprio_stats,
            language_encoder=self.language_encoder,
            policy_config=dataclasses.replace(self.policy_config, **changes),
        )
        out.render_size, out.train_crop = self.render_size, self.train_crop
        return out

    @property
    def t(self) -> int:
        """Steps taken since the last reset."""
        if self._state is None:
            raise RuntimeError("Policy.reset(instruction) must be called before act()")
        return self._t

    def reset(self, instruction: str | Sequence[str] | None = None) -> None:
        """Starts an episode in every environment.

        Args:
          instruction: one string for all environments or one per environment.
        """
        c = self.config.predictor
        if c.use_language:
            if instruction is None:
                raise ValueError("reset() needs the instruction (the model uses language)")
            texts = (
                [instruction] * self.num_envs if isinstance(instruction, str) else list(instruction)
            )
            if len(texts) != self.num_envs:
                raise ValueError(
                    f"reset() got {len(texts)} instructions for {self.num_envs} environments"
                )
            if self.policy_config.prompt_normalization == "reference":
                texts = [reference_prompt(t) for t in texts]
            self.prompts = texts
            emb, mask = self.language_encoder(texts)
            want = (self.num_envs, c.language_len, c.language_dim)
            if tuple(np.shape(emb)) != want:
                raise ValueError(
                    f"language encoder returned shape {np.shape(emb)}, expected {want}"
                )
            language = _language_jit(
                self.model, self.params, jnp.asarray(emb), jnp.asarray(mask, bool)
            )
        else:
            language = step_lib.Language(prefix=None, cross=None)
        self._state = _init_jit(self.model, language, self.num_envs, self.history)
        self._t = 0
        g = self.config
        self._executed = np.zeros((self.num_envs, g.chunk, g.action_dim), np.float32)
        self._awaiting_executed = False
        self.last_actions_normalized = None

    def act(self, observation) -> np.ndarray:
        """Observation of every environment -> (N, C, A) denormalised action chunks."""
        if self._state is None:
            raise RuntimeError("Policy.reset(instruction) must be called before act()")
        if self._awaiting_executed and self.policy_config.prev_action == "executed":
            raise RuntimeError(
                "PolicyConfig.prev_action='executed': call observe_executed(actions) with "
                "the actions run since the last act() before the next act()"
            )
        g = self.config
        obs = validate_observation(
            observation,
            num_envs=self.num_envs,
            views=g.views,
            image_size=g.image_size,
            proprio_dim=g.proprio_dim,
            max_abs_proprio=self.policy_config.max_abs_proprio,
        )
        proprio = obs["proprio"]
        if self.proprio_stats is not None:
            proprio = self.proprio_stats.normalize(proprio)
        step = self._steps[step_lib.phase_for(self._t, self.history)]
        actions, self._state = step(
            self.params,
            self._state,
            jnp.asarray(obs["images"]),
            jnp.asarray(proprio),
            jnp.asarray(obs["view_mask"]),
        )
        self._t += 1
        norm = np.asarray(actions)
        self.last_actions_normalized = norm
        self._awaiting_executed = True
        return self.action_stats.denormalize(norm)

    def observe_executed(self, actions) -> None:
        """Reports the actions run since the last :meth:`act`, in act()'s raw units.

        Args:
          actions: (N, K, A), 1 <= K <= C: the first K actions of the chunk as the robot
            (or simulator) ran them, after any clipping or gripper thresholding.

        With ``prev_action="executed"`` the next step's previous-action chunk becomes the
        normalised last C executed actions (earlier calls and, at an episode start, the
        zero chunk fill the front when K < C), and this call is required after every
        act(). With ``"predicted"`` the actions are checked and otherwise unused.
        """
        if self._state is None or not self._awaiting_executed:
            raise RuntimeError(
                "observe_executed() reports the actions of the last act(); call act() first"
            )
        g = self.config
        a = np.asarray(actions)
        if (
            a.ndim != 3
            or a.shape[0] != self.num_envs
            or a.shape[2] != g.action_dim
            or not 1 <= a.shape[1] <= g.chunk
        ):
            raise ValueError(
                f"observe_executed: actions have shape {a.shape}, expected "
                f"(N={self.num_envs}, K, {g.action_dim}) with 1 <= K <= C={g.chunk}"
            )
        if not np.issubdtype(a.dtype, np.number):
            raise ValueError(f"observe_executed: actions have dtype {a.dtype}, expected float")
        bad = ~np.isfinite(a).all(axis=(1, 2))
        if bad.any():
            raise ValueError(
                f"observe_executed: NaN/inf actions in env(s) {np.flatnonzero(bad)[:8].tolist()}"
            )
        self._awaiting_executed = False
        if self.policy_config.prev_action != "executed":
            return
        norm = self.action_stats.normalize(a.astype(np.float32))
        self._executed = np.concatenate([self._executed, norm], axis=1)[:, -g.chunk :]
        self._state = {**self._state, "last_action": jnp.asarray(self._executed)}
