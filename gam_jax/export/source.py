"""What an export reads: a policy directory, a trainer run directory or a reference ``.pt``.

* a policy directory (``gam_jax.policy.save_policy``: ``policy.json`` + ``params.safetensors``);
  the trainer writes one beside every checkpoint (``RUN_DIR/policy_STEP``), so this covers
  trainer checkpoints;
* a trainer run directory: its newest complete ``policy_STEP`` directory is used;
* a reference GAM training checkpoint (``.pt``, read with
  ``gam_jax.weights.gam_reference.load_checkpoint``): its unmodelled tensors (the DA3 camera
  encoder / decoder, the unused Stage-1 extras and ``text_conditioner_proj``) and its raw
  config are kept, so a ``gam-reference`` export reproduces the file's tensors.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.models.gam import GAMConfig
from gam_jax.policy import NormStats
from gam_jax.policy.checkpoint import FORMAT as POLICY_FORMAT
from gam_jax.policy.checkpoint import PARAMS_FILE, REFERENCE_SUFFIXES, SPEC_FILE, step_of_dir
from gam_jax.utils.config import from_dict

# student_da3 entries of a reference checkpoint that gam_jax neither models nor derives.
STAGE1_EXTRAS = (
    "action_token",
    "action_timestep_embed",
    "action_view_embed",
    "action_input_proj.",
    "encoder_mean",
    "encoder_std",
)


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """A GAM ready to export.

    Attributes:
      config, params: the GAM.
      action_stats, proprio_stats: the training normalisation (proprio None = the model
        reads normalised proprio).
      source: the path read; kind: ``"policy"`` or ``"reference"``.
      step: training step if known (``policy_STEP`` name, ``policy.json["step"]``, the
        reference's ``train_steps``).
      t5, tokenizer: the language encoder the policy names.
      da3_extras: net-level DA3 tensors gam_jax does not model (``cam_enc.*``,
        ``cam_dec.*``, ...), needed for a strict load of the whole DA3 network.
      stats_key: dataset key of the stats (reference checkpoints).
      reference: for reference sources: ``{"student_da3": {stage-1 extras},
        "text_conditioner_proj": {...}, "config": raw config}``.
    """

    config: GAMConfig
    params: dict
    action_stats: NormStats
    proprio_stats: NormStats | None
    source: str
    kind: str
    step: int | None = None
    t5: str | None = None
    tokenizer: str = "hf"
    da3_extras: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    stats_key: str | None = None
    reference: dict[str, Any] | None = None


def resolve(path: str | Path) -> Path:
    """The policy directory or reference file that ``path`` names (a run dir -> newest)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if path.is_file():
        if path.suffix in REFERENCE_SUFFIXES:
            return path
        raise ValueError(
            f"{path}: not a policy directory or a reference checkpoint ({REFERENCE_SUFFIXES})"
        )
    if (path / SPEC_FILE).is_file():
        return path
    steps = []
    for child in path.iterdir():
        step = step_of_dir(child)
        if step is not None and (child / SPEC_FILE).is_file() and (child / PARAMS_FILE).is_file():
            steps.append((step, child))
    if not steps:
        raise FileNotFoundError(
            f"{path}: neither a policy directory ({SPEC_FILE}) nor a run directory with "
            "complete policy_STEP directories"
        )
    return max(steps)[1]


def _step_of(directory: Path, spec: Mapping[str, Any]) -> int | None:
    if spec.get("step") is not None:
        return int(spec["step"])
    return step_of_dir(directory)


def _read_policy(directory: Path) -> Checkpoint:
    from gam_jax.export.manifest import read_json
    from gam_jax.weights import params_io

    spec_file = directory / SPEC_FILE
    spec = read_json(spec_file, POLICY_FORMAT)
    for key in ("config", "action_stats"):
        if key not in spec:
            raise ValueError(f"{spec_file}: missing key {key!r}")
    config = from_dict(GAMConfig, spec["config"], _where=f"{spec_file}: config")
    params, _ = params_io.load_params(directory / PARAMS_FILE)
    proprio = spec.get("proprio_stats")
    return Checkpoint(
        config=config,
        params=params,
        action_stats=NormStats.from_dict(spec["action_stats"]),
        proprio_stats=None if proprio is None else NormStats.from_dict(proprio),
        source=str(directory),
        kind="policy",
        step=_step_of(directory, spec),
        t5=spec.get("t5"),
        tokenizer=spec.get("tokenizer", "hf"),
    )


def _read_reference(
    path: Path, *, use_ema: bool, stats_key: str | None, allow_pickle: bool
) -> Checkpoint:
    import torch

    from gam_jax.weights import gam_reference
    from gam_jax.weights.io import strip_prefixes, to_numpy

    try:
        raw = torch.load(path, map_location="cpu", weights_only=not allow_pickle)
    except Exception as e:
        if allow_pickle:
            raise
        raise ValueError(
            f"{path}: torch.load(weights_only=True) failed ({type(e).__name__}: {e}). If you "
            "trust the file, pass --allow-pickle."
        ) from None
    ck = gam_reference.load_checkpoint(raw, use_ema=use_ema, stats_key=stats_key)
    student = strip_prefixes({k: to_numpy(v, k) for k, v in raw["student_da3"].items()})
    stage1 = {k: v for k, v in student.items() if k.startswith(STAGE1_EXTRAS)}
    text = raw.get("text_conditioner_proj")
    text = None if text is None else {k: to_numpy(v, k) for k, v in text.items()}
    prefix = "da3_model.model."
    extras = {k[len(prefix) :]: v for k, v in ck.extra_student_da3.items()}
    pred = ck.raw_config.get("predictor") or {}
    return Checkpoint(
        config=ck.config,
        params=ck.params,
        action_stats=ck.action_stats,
        proprio_stats=ck.proprio_stats,
        source=str(path),
        kind="reference",
        step=ck.train_steps,
        t5=pred.get("t5_model"),
        da3_extras=extras,
        stats_key=ck.stats_key,
        reference={"student_da3": stage1, "text_conditioner_proj": text, "config": ck.raw_config},
    )


def read_da3_extras(source: str | Path, config: GAMConfig) -> dict[str, np.ndarray]:
    """The unmodelled DA3 groups (camera encoder / decoder, Gaussian head) of a DA3
    checkpoint (hub dir or file, ``.pth``, Track4World): what a strict load of the whole
    DA3 network needs beside gam_jax's backbone and head. Net-level keys."""
    from gam_jax.weights import da3 as da3_weights
    from gam_jax.weights.io import read_state_dict

    raw, where = read_state_dict(source)
    sd, _ = da3_weights.normalize_keys(raw)
    name = da3_weights.detect_config(sd)
    if name != config.backbone.name:
        raise ValueError(
            f"{where} holds a {name} network, but the policy's backbone is "
            f"{config.backbone.name!r}; pass the DA3 checkpoint its training started from"
        )
    prefixes = tuple(da3_weights.GROUPS.values())
    extras = {k: np.asarray(v) for k, v in sd.items() if k.startswith(prefixes)}
    if not extras:
        raise ValueError(f"{where}: no {sorted(da3_weights.GROUPS)} tensors to take")
    return extras


def read_checkpoint(
    path: str | Path,
    *,
    use_ema: bool = False,
    stats_key: str | None = None,
    allow_pickle: bool = False,
    da3_extras: str | Path | None = None,
) -> Checkpoint:
    """Reads a policy directory, a run directory (newest ``policy_STEP``) or a reference
    ``.pt`` (``use_ema``, ``stats_key``, ``allow_pickle`` apply to these).

    ``da3_extras``: a DA3 checkpoint to take the unmodelled DA3 groups from (see
    :func:`read_da3_extras`); it replaces those a reference file carries.
    """
    resolved = resolve(path)
    if resolved.is_dir():
        if use_ema or stats_key:
            raise ValueError(f"{resolved}: use_ema / stats_key apply to reference .pt files only")
        ck = _read_policy(resolved)
    else:
        ck = _read_reference(
            resolved, use_ema=use_ema, stats_key=stats_key, allow_pickle=allow_pickle
        )
    if da3_extras is not None:
        ck = dataclasses.replace(ck, da3_extras=read_da3_extras(da3_extras, ck.config))
    return ck
