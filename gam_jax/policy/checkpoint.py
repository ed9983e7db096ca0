"""Policy checkpoints: everything a rollout needs, saved together and loaded in one call.

    from gam_jax.policy import load_policy, save_policy

    save_policy("runs/gam/policy", cfg, params, action_stats, proprio_stats,
                t5="google-t5/t5-base")
    policy = load_policy("runs/gam/policy", num_envs=64)       # -> Policy
    policy = load_policy("gam_stage2.pt", num_envs=64,          # a reference checkpoint
                         t5="/ckpt/t5-base", allow_pickle=True)

A policy directory holds

* ``params.safetensors``: the GAM params (:func:`gam_jax.weights.params_io.save_params`);
* ``policy.json``: ``{"format", "config" (GAMConfig as a dict), "action_stats",
  "proprio_stats", "t5", "tokenizer"}``; ``t5`` is a T5 checkpoint directory (relative
  paths resolve against the policy directory), a hub id, or null for models without
  language; ``tokenizer`` is ``"hf"`` (the tokenizer files beside the T5 weights) or
  ``"bytes"`` (:class:`gam_jax.models.t5.ByteTokenizer`, for models trained with it);
  ``render_size`` (optional): the camera side the training frames were rendered at
  before the data pipeline resized them to the model's (``launch/evaluate.py`` renders
  at it and resizes the same way; null or absent = the model's own side);
  ``train_crop`` (optional): ``{"area", "wrist"}``, the training frames' crop (its area
  fraction, whether the wrist view was cropped); ``launch/evaluate.py`` centre-crops as
  much by default, so that the policy sees the field of view it was trained on;
* ``t5/``: a copy of the T5 checkpoint when saved with ``bundle_t5=True``.

``load_policy`` also reads the reference GAM's training checkpoint (``.pt``, through
:func:`gam_jax.weights.gam_reference.load_checkpoint`); such files do not carry the T5
weights, so they come from ``t5=`` or the ``predictor.t5_model`` the file names.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from gam_jax.models import t5 as t5_lib
from gam_jax.models.gam import GAMConfig
from gam_jax.policy.normalization import NormStats
from gam_jax.policy.policy import LanguageEncoder, Policy, PolicyConfig
from gam_jax.utils import files
from gam_jax.utils.config import from_dict, to_dict
from gam_jax.weights import t5 as t5_weights

FORMAT = "gam_jax.policy/1"
SPEC_FILE = "policy.json"
PARAMS_FILE = "params.safetensors"
BUNDLED_T5 = "t5"
TOKENIZERS = ("hf", "bytes")
REFERENCE_SUFFIXES = (".pt", ".pth", ".ckpt", ".bin")
# A training run's policy directories are WORKDIR/policy_<step> (the trainer writes them,
# the evaluators and the exporter find the newest by this name).
STEP_DIR_PREFIX = "policy_"


def step_dir_name(step: int) -> str:
    """``policy_<step>``: the name of a run's policy directory at ``step``."""
    return f"{STEP_DIR_PREFIX}{int(step)}"


def step_of_dir(name: str | Path) -> int | None:
    """The step of a ``.../policy_<step>`` name or path, else None."""
    head, _, tail = Path(name).name.partition(STEP_DIR_PREFIX)
    return int(tail) if not head and tail.isdigit() else None


def save_policy(
    directory: str | Path,
    config: GAMConfig,
    params: Mapping,
    action_stats: NormStats,
    proprio_stats: NormStats | None = None,
    *,
    t5: str | Path | None = t5_weights.PAPER_HUB_ID,
    tokenizer: str = "hf",
    bundle_t5: bool = False,
    overwrite: bool = False,
    render_size: int | None = None,
    train_crop: tuple[float, bool] | None = None,
) -> Path:
    """Writes a policy directory (atomically: a crash leaves no half-written directory).

    Args:
      directory: where to write; must not exist unless ``overwrite``.
      config, params: the GAM config and params.
      action_stats, proprio_stats: the normalisation the model was trained with.
      t5: T5 checkpoint directory or hub id (ignored when the model has no language).
      tokenizer: ``"hf"`` or ``"bytes"`` (see the module docstring).
      bundle_t5: copy the local ``t5`` directory into the policy directory.
      render_size: the camera side of the training frames before the pipeline resized
        them (the simulator demonstrations' side); None = the model's image size.
      train_crop: (area, wrist) of the training frames' crop (area fraction in (0, 1];
        wrist: whether the wrist view was cropped too); None = none recorded.
    """
    from gam_jax.weights import params_io

    directory = Path(directory)
    if tokenizer not in TOKENIZERS:
        raise ValueError(f"save_policy: tokenizer must be one of {TOKENIZERS}, got {tokenizer!r}")
    if directory.exists() and not overwrite:
        raise FileExistsError(f"{directory} exists; pass overwrite=True to replace it")
    uses_language = config.predictor.use_language
    if uses_language and t5 is None:
        raise ValueError("save_policy: the model uses language; name its T5 checkpoint (t5=...)")
    t5_entry = None
    if uses_language:
        t5_entry = str(t5)
        if bundle_t5 and not Path(t5).is_dir():
            raise ValueError(f"save_policy: bundle_t5 needs a local T5 directory, got {t5!r}")
    spec = {
        "format": FORMAT,
        "config": to_dict(config),
        "action_stats": action_stats.to_dict(),
        "proprio_stats": None if proprio_stats is None else proprio_stats.to_dict(),
        "t5": BUNDLED_T5 if (uses_language and bundle_t5) else t5_entry,
        "tokenizer": tokenizer,
    }
    if render_size is not None and render_size != config.image_size:
        spec["render_size"] = int(render_size)
    if train_crop is not None:
        area, wrist = train_crop
        if not 0.0 < area <= 1.0:
            raise ValueError(f"save_policy: train_crop area must be in (0, 1], got {area}")
        spec["train_crop"] = {"area": float(area), "wrist": bool(wrist)}
    with files.atomic_directory(directory, overwrite=overwrite) as tmp:
        params_io.save_params(params, tmp / PARAMS_FILE, config=spec["config"])
        if uses_language and bundle_t5:
            shutil.copytree(t5, tmp / BUNDLED_T5)
        (tmp / SPEC_FILE).write_text(json.dumps(spec, indent=2, sort_keys=True) + "\n")
    return directory


def text_encoder_from(
    t5: str | Path, language_len: int, language_dim: int, tokenizer: str = "hf"
) -> LanguageEncoder:
    """A cached :class:`gam_jax.models.t5.TextEncoder` from a T5 directory or hub id.

    ``tokenizer="hf"`` requires the HF tokenizer files beside the weights (the byte
    fallback would give a t5-base model ids it was never trained on).
    """
    if tokenizer not in TOKENIZERS:
        raise ValueError(f"tokenizer must be one of {TOKENIZERS}, got {tokenizer!r}")
    config, params = t5_weights.load(t5, max_length=language_len)
    if config.d_model != language_dim:
        raise ValueError(
            f"T5 checkpoint {t5}: d_model {config.d_model}, but the policy was trained on "
            f"{language_dim}-dim language embeddings"
        )
    if tokenizer == "hf":
        tok = t5_weights.load_tokenizer(t5, max_length=language_len, fallback="error")
    else:
        tok = t5_lib.ByteTokenizer(language_len, vocab_size=config.vocab_size)
    return t5_lib.TextEncoder(params, config, tok)


def _read_spec(directory: Path) -> dict[str, Any]:
    spec_file = directory / SPEC_FILE
    if not spec_file.is_file():
        raise FileNotFoundError(
            f"{directory} is not a policy directory: no {SPEC_FILE} (write one with "
            "gam_jax.policy.save_policy, or pass a reference .pt checkpoint)"
        )
    spec = files.read_json(spec_file, FORMAT)
    missing = [k for k in ("config", "action_stats", "t5", "tokenizer") if k not in spec]
    if missing:
        raise ValueError(f"{spec_file}: missing keys {missing}")
    return spec


def _resolve_t5(entry: str | Path | None, base: Path | None) -> str | Path | None:
    if entry is None or base is None:
        return entry
    local = base / entry
    return local if local.exists() else entry  # else a hub id or an absolute path


def load_policy(
    source: str | Path,
    num_envs: int = 1,
    *,
    history: int | None = None,
    t5: str | Path | None = None,
    tokenizer: str | None = None,
    language_encoder: LanguageEncoder | Callable | None = None,
    use_ema: bool = False,
    stats_key: str | None = None,
    allow_pickle: bool = False,
) -> Policy:
    """A ready :class:`Policy` from a policy directory or a reference ``.pt`` checkpoint.

    Args:
      source: a directory written by :func:`save_policy`, or a reference GAM training
        checkpoint file.
      num_envs: environments stepped together.
      history: context window; None = the model's.
      t5: T5 checkpoint directory or hub id, overriding what the checkpoint names.
      tokenizer: ``"hf"`` or ``"bytes"``; None = the checkpoint's (reference: ``"hf"``).
      language_encoder: a ready ``texts -> (emb, mask)`` function; skips the T5 loading.
      use_ema, stats_key, allow_pickle: reference checkpoints only (see
        :func:`gam_jax.weights.gam_reference.load_checkpoint`).
    """
    source = Path(source)
    if not source.exists():
        raise FileNotFoundError(f"policy checkpoint not found: {source}")
    if source.is_dir():
        from gam_jax.weights import params_io

        spec = _read_spec(source)
        config = from_dict(GAMConfig, spec["config"])
        params, _ = params_io.load_params(source / PARAMS_FILE)
        action_stats = NormStats.from_dict(spec["action_stats"])
        proprio = spec.get("proprio_stats")
        proprio_stats = None if proprio is None else NormStats.from_dict(proprio)
        t5_entry, tok_entry, base = spec["t5"], spec["tokenizer"], source
        render_size = spec.get("render_size")
        crop = spec.get("train_crop")
        train_crop = None if crop is None else (float(crop["area"]), bool(crop["wrist"]))
    elif source.suffix in REFERENCE_SUFFIXES:
        from gam_jax.weights import gam_reference

        ckpt = gam_reference.load_checkpoint(
            source, use_ema=use_ema, stats_key=stats_key, allow_pickle=allow_pickle
        )
        config, params = ckpt.config, ckpt.params
        action_stats, proprio_stats = ckpt.action_stats, ckpt.proprio_stats
        pred = ckpt.raw_config.get("predictor") or {}
        t5_entry, tok_entry, base = pred.get("t5_model", t5_weights.PAPER_HUB_ID), "hf", None
        render_size = train_crop = None
    else:
        raise ValueError(
            f"{source}: not a policy directory or a reference checkpoint "
            f"(one of {REFERENCE_SUFFIXES})"
        )
    if config.predictor.use_language and language_encoder is None:
        t5_src = t5 if t5 is not None else _resolve_t5(t5_entry, base)
        if t5_src is None:
            raise ValueError(f"{source}: the model uses language but names no T5 checkpoint")
        language_encoder = text_encoder_from(
            t5_src,
            config.predictor.language_len,
            config.predictor.language_dim,
            tokenizer or tok_entry,
        )
    policy = Policy(
        config,
        params,
        action_stats,
        proprio_stats,
        language_encoder=language_encoder,
        policy_config=PolicyConfig(num_envs=num_envs, history=history),
    )
    policy.render_size = render_size
    policy.train_crop = train_crop
    return policy
