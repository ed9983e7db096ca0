"""Periodic evaluation during training: the MJX evaluator on a small nominal suite.

    evaluator = PeriodicEval(cfg, stats, language)   # builds nothing yet
    scalars = evaluator(state)   # {"eval/success/<task>": rate, ..., "eval/success_mean": m}

Every ``TrainConfig.eval.every`` steps the trainer hands its current state to a
:class:`PeriodicEval`: the full params become a :class:`gam_jax.policy.Policy` (the model
config, normalisation statistics and instruction encoder of the run, as in the policy
directories the trainer writes), and :func:`gam_jax.sim.evaluator.run` rolls it out on
``eval.episodes`` nominal episodes (no perturbation) of every task of ``eval.suite`` on the
same accelerators. The episodes are drawn from ``TrainConfig.seed`` alone, so every
evaluation of a run sees the same scenes and the curve over steps compares like with like.

The batched environment (MJX-Warp scene, renderer, jitted physics) is built on the first
call and kept for the rest of the run; the policy step compiles once as well (the params
are an argument, not a constant). Its cameras render at the side the run's
demonstrations were rendered at (:func:`render_size`) and the frames are resized to
``cfg.model.image_size`` with the data pipeline's bicubic kernel, as the pipeline resized the
demonstrations into training frames; it executes ``cfg.model.chunk`` actions open loop per policy call. At most ``eval.num_envs``
worlds run together, never more than there are episodes
(:func:`gam_jax.sim.evaluator.batch_size`). Warp's messages follow
:mod:`gam_jax.utils.console` (quiet unless ``--verbose``).

Multi-host: gathering the params is a collective, so every process calls the evaluator;
only process 0 simulates (the others return ``{}`` and wait at the next step's
collectives). Params are copied to the first local device in float32, on top of the
training state (about 5 GiB for gam-giant).

Exit: after MJX-Warp has run, the interpreter can hang at exit (as for every simulator
script, see :mod:`gam_jax.sim.cli`). Everything the trainer writes is committed before
:func:`gam_jax.train.train` returns, so a script that trains with ``eval.every > 0`` should
flush and leave with ``os._exit``; tests run such a training in a subprocess
(``tests/train/_eval_worker.py``), never inside pytest.

Final evaluation (:func:`final_evaluation`, ``TrainConfig.eval.final``): after training,
``launch/pretrain.py`` loads the newest policy directory the trainer wrote (the file a user
would evaluate, not the in-memory state) and runs :func:`gam_jax.sim.report.evaluate` on
``eval.final_episodes`` episodes per task of ``eval.final_suite``, nominal and under each
``eval.final_perturb`` setting, with scenes drawn from ``eval.final_seed``; it writes
``WORKDIR/eval/{report.json, rollouts.mp4, rollouts.png}`` as ``launch/evaluate.py`` does.

Layering: this module sits at the top of ``gam_jax.train`` (beside ``trainer.py``, which
imports it lazily and only when ``eval.every > 0``); the helpers both need (host params,
normalisation statistics) live in :mod:`gam_jax.train.policies`, so this module never imports
the trainer. It imports ``gam_jax.sim`` and ``gam_jax.policy``, and the MJX-Warp environment
only when the first evaluation runs.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import numpy as np

from gam_jax.sim import evaluator as sim_eval
from gam_jax.train.config import TrainConfig

# render_size: the camera side of the run's evaluations, its demonstrations' (the policy
# gets the frames resized to the model's side, as the pipeline resized them into training
# frames).
from gam_jax.train.policies import host_params, norm_stats, render_size, train_crop

PREFIX = "eval/"


def _policy_size(cfg: TrainConfig) -> int | None:
    return sim_eval.policy_image_size(render_size(cfg), cfg.model.image_size)


def _crop(cfg: TrainConfig) -> dict:
    """EvalConfig's crop fields: the centre crop matching the training frames' crop."""
    crop = train_crop(cfg)
    return {} if crop is None else {"crop_area": crop[0], "crop_wrist": crop[1]}


def sim_config(cfg: TrainConfig) -> sim_eval.EvalConfig:
    """The simulator's evaluation settings for a training run (nominal scenes only)."""
    return sim_eval.EvalConfig(
        suite=cfg.eval.suite,
        episodes=cfg.eval.episodes,
        perturb=(),
        chunk=cfg.model.chunk,
        seed=cfg.seed,
        video_envs=0,
        image_size=_policy_size(cfg),
        **_crop(cfg),
    )


def final_sim_config(cfg: TrainConfig, num_envs: int | None = None) -> sim_eval.EvalConfig:
    """The simulator's settings of the final evaluation; ``num_envs`` (the batch, when
    known) caps the filmed episodes."""
    e = cfg.eval
    video = e.final_video_envs if num_envs is None else min(e.final_video_envs, num_envs)
    return sim_eval.EvalConfig(
        suite=e.final_suite,
        episodes=e.final_episodes,
        perturb=tuple(e.final_perturb),
        chunk=cfg.model.chunk,
        seed=e.final_seed,
        video_envs=video,
        image_size=_policy_size(cfg),
        **_crop(cfg),
    )


def final_evaluation(
    cfg: TrainConfig, policy_dir: str | Path, out: str | Path, *, progress: bool = True
) -> dict:
    """Evaluates a run's policy directory in the simulator; returns the report.

    Args:
      cfg: the run config (``cfg.eval`` says what to evaluate, ``cfg.model`` the camera
        side and chunk).
      policy_dir: a ``policy_STEP`` directory of the run.
      out: where ``report.json``, ``rollouts.mp4`` and ``rollouts.png`` go.

    A report of the same policy directory and settings already in ``out`` is returned as
    it is (``"reused": True``): running a finished command again does not re-simulate.
    """
    import json

    from gam_jax.policy import load_policy
    from gam_jax.sim import report
    from gam_jax.sim.controller import ControlConfig
    from gam_jax.sim.policies import GAMPolicy

    sim_cfg = final_sim_config(cfg)
    num_envs = sim_eval.batch_size(sim_cfg, cfg.eval.num_envs)
    sim_cfg = final_sim_config(cfg, num_envs)
    out, policy_dir = Path(out), Path(policy_dir)
    extra = {
        "checkpoint": str(policy_dir),
        "run": cfg.name,
        "eval_config": dataclasses.asdict(sim_cfg),
        "video_size": cfg.eval.final_video_size,
        "render_size": render_size(cfg),
        # A policy directory rewritten by another run of the same workdir is not reused.
        "policy_written": (policy_dir / "policy.json").stat().st_mtime,
    }
    old = out / "report.json"
    if old.exists():
        prev = json.loads(old.read_text())
        if {k: prev.get(k) for k in extra} == json.loads(json.dumps(extra)):
            return {**prev, "reused": True}
    policy = load_policy(policy_dir, num_envs=num_envs)
    control = ControlConfig()
    from gam_jax.sim.env import BatchedEnv, EnvConfig  # MJX-Warp: a slow import, last

    env_cfg = EnvConfig(control=control, image_size=render_size(cfg), depth=False)
    t0 = time.time()
    env = BatchedEnv(
        env_cfg,
        num_envs=num_envs,
        render=True,
        video_envs=sim_cfg.video_envs,
        video_size=cfg.eval.final_video_size,
    )
    extra["build_seconds"] = time.time() - t0
    adapter = GAMPolicy(policy, control, name=policy_dir.name)
    return report.evaluate(env, adapter, sim_cfg, out, extra=extra, progress=progress)


def policy_model_config(cfg: TrainConfig):
    """The model config the rollout policy runs: float32 params (as the gathered ones)."""
    bb = dataclasses.replace(cfg.model.backbone, param_dtype="float32")
    return dataclasses.replace(cfg.model, backbone=bb)


def scalars(summary: dict) -> dict[str, float]:
    """``{"eval/success/<task>": rate, "eval/success_mean": mean over tasks}`` of a
    :func:`gam_jax.sim.evaluator.summarize` result."""
    per_task = {k: float(v["success"]) for k, v in summary["per_task"].items()}
    out = {f"{PREFIX}success/{k}": v for k, v in per_task.items()}
    rates = [v for v in per_task.values() if not math.isnan(v)]
    out[f"{PREFIX}success_mean"] = float(np.mean(rates)) if rates else float("nan")
    return out


class PeriodicEval:
    """Evaluates training states in the simulator; one environment for the whole run.

    Args:
      cfg: the run config (``cfg.eval`` says what to evaluate).
      stats: ``{dataset: DatasetStats}`` of the run (empty for synthetic data: identity
        normalisation); ``cfg.eval_dataset`` (default: the first) is the one used.
      language: the run's :class:`gam_jax.train.language.Language` (None when the model
        uses no language).
    """

    def __init__(self, cfg: TrainConfig, stats: dict, language=None):
        from gam_jax.sim.controller import ControlConfig

        self.cfg = cfg
        # Validated here, at the start of the run, not at the first evaluation step.
        self.sim_cfg = sim_config(cfg)
        self.num_envs = sim_eval.batch_size(self.sim_cfg, cfg.eval.num_envs)
        self.action_stats, self.proprio_stats = norm_stats(stats, cfg.eval_dataset)
        if cfg.model.predictor.use_language and language is None:
            raise ValueError("PeriodicEval: the model uses language; pass the run's language")
        self.language = language
        self.model_config = policy_model_config(cfg)
        self.control = ControlConfig()
        self._env = None
        self.calls = 0

    @property
    def env(self):
        """The batched environment, built on first use (MJX-Warp; slow to build)."""
        if self._env is None:
            # Warp's lines follow gam_jax.utils.console's verbosity (BatchedEnv sets it up).
            from gam_jax.sim.env import BatchedEnv, EnvConfig

            env_cfg = EnvConfig(control=self.control, image_size=render_size(self.cfg), depth=False)
            self._env = BatchedEnv(env_cfg, num_envs=self.num_envs, render=True)
        return self._env

    def policy(self, params: dict):
        """A rollout policy over ``num_envs`` worlds from full float32 host params."""
        from gam_jax.policy import Policy, PolicyConfig
        from gam_jax.sim.policies import GAMPolicy

        # On one device once, not copied from the host at every policy call.
        params = jax.device_put(params, jax.local_devices()[0])
        policy = Policy(
            self.model_config,
            params,
            self.action_stats,
            self.proprio_stats,
            language_encoder=self.language,
            policy_config=PolicyConfig(num_envs=self.num_envs),
        )
        return GAMPolicy(policy, self.control, name="train-eval")

    def __call__(self, state) -> dict[str, float]:
        """Success rates of ``state``'s params (``{}`` on processes other than 0)."""
        params = host_params(state)  # a collective on multi-host: every process calls it
        if jax.process_index() != 0:
            return {}
        t0 = time.time()
        results = sim_eval.run(self.env, self.policy(params), self.sim_cfg, progress=False)
        self.calls += 1
        out = scalars(sim_eval.summarize(results))
        out[f"{PREFIX}seconds"] = time.time() - t0
        return out
