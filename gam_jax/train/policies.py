"""A training state as a policy: host params, normalisation, ``policy_STEP`` directories.

Shared by the training loop (:mod:`gam_jax.train.trainer`, which writes a policy directory
beside every checkpoint) and the periodic evaluation (:mod:`gam_jax.train.evaluation`, which
rolls the current params out in the simulator); both import this module, neither the other.

A policy directory is written into a temporary ``.policy_STEP.*`` directory and renamed
(:func:`gam_jax.policy.checkpoint.save_policy`). A kill between the checkpoint's commit and
that rename leaves the temporary and no ``policy_STEP``: :func:`remove_temporaries` clears
the former and the trainer writes the latter again from the restored state on the rerun.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import jax
import numpy as np

from gam_jax.models.da3.scan import unstack_blocks
from gam_jax.policy.checkpoint import STEP_DIR_PREFIX as PREFIX
from gam_jax.policy.checkpoint import step_dir_name, step_of_dir
from gam_jax.train import state as state_lib
from gam_jax.train.config import TrainConfig


def per_block(model):
    """``model`` with the DA3 blocks unrolled (the layout of every file we read or write)."""
    return model.replace(backbone=dataclasses.replace(model.backbone, scan=False))


def norm_stats(stats: dict, name: str | None):
    """(action, proprio) NormStats of dataset ``name`` (default: the first)."""
    from gam_jax.normalization import NormStats

    if not stats:
        return NormStats.identity(7), NormStats.identity(7)
    name = name or next(iter(stats))
    if name not in stats:
        raise ValueError(f"TrainConfig.eval_dataset={name!r} is not in the mixture {list(stats)}")
    s = stats[name]
    return NormStats.from_dataset_stats(s, "action"), NormStats.from_dataset_stats(s, "proprio")


def host_params(state) -> dict:
    """Full params as float32 numpy on every process (gathered across hosts)."""
    params = state_lib.full_params(state)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        params = multihost_utils.process_allgather(params, tiled=True)
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), jax.device_get(params))


def policy_dir(workdir: str | Path, step: int) -> Path:
    return Path(workdir) / step_dir_name(step)


def write_policy(cfg: TrainConfig, state, step: int, stats: dict, language) -> Path:
    """``workdir/policy_STEP``: a params-only policy directory (process 0 writes it; every
    process calls this, the params gather is a collective)."""
    from gam_jax.policy.checkpoint import save_policy
    from gam_jax.train.checkpoints import check_space, tree_bytes

    params = host_params(state)
    out = policy_dir(Path(cfg.workdir).expanduser().resolve(), step)
    # Every process checks (the run directory is shared): one raising alone would leave
    # the others waiting in the next collective.
    check_space(
        out.parent, tree_bytes(params), out.name, " or turn them off (--checkpoint.no-policy)"
    )
    if jax.process_index() != 0:
        return out
    action, proprio = norm_stats(stats, cfg.eval_dataset)
    if cfg.model.backbone.scan:
        params = {**params, "da3": unstack_blocks(params["da3"], cfg.model.backbone)}
    model = per_block(cfg.model)
    model = model.replace(backbone=dataclasses.replace(model.backbone, param_dtype="float32"))
    bundle = language is not None and language.tokenizer == "bytes"
    return save_policy(
        out,
        model,
        params,
        action,
        proprio,
        t5=None if language is None else language.source,
        tokenizer="bytes" if language is None else language.tokenizer,
        bundle_t5=bundle,
        overwrite=True,
        render_size=render_size(cfg),
        train_crop=train_crop(cfg),
    )


def train_crop(cfg: TrainConfig) -> tuple[float, bool] | None:
    """(area, wrist) of the random crop the run's training frames went through
    (``cfg.data.augment``: the crop's area fraction, whether the wrist view was cropped);
    None for synthetic batches, which are not cropped. Policy directories record it and the
    run's simulator evaluations centre-crop as much: frames shown uncropped would give the
    policy a field of view ``1 / sqrt(area)`` wider than any it was trained on."""
    if cfg.source != "rlds":
        return None
    aug = cfg.data.augment
    return float(aug.crop_area), bool(aug.crop_wrist)


def render_size(cfg: TrainConfig) -> int:
    """The camera side of the run's training frames before the pipeline resized them: for
    a run on data, the side its episode records say they were written at (the simulator's
    demonstrations written by :class:`gam_jax.data.sim_records.SimRecordWriter`, grain
    backend), else its demonstrations' (:func:`gam_jax.train.config.demo_image_size`,
    what ``launch/pretrain.py`` writes); for synthetic batches the model's. Policy
    directories record it; the run's simulator evaluations render at it and resize to the
    model's side as the pipeline did."""
    from gam_jax.train.config import demo_image_size

    if cfg.source != "rlds":
        return cfg.model.image_size
    recorded = _recorded_image_size(cfg)
    return recorded if recorded is not None else demo_image_size(cfg)


def _recorded_image_size(cfg: TrainConfig) -> int | None:
    """``source.image_size`` of the evaluation dataset's episode records, if it has one."""
    if not cfg.data.reads_episode_records:
        return None
    from gam_jax.data import episode_record as er
    from gam_jax.data.errors import DataError

    specs = {s.name: s for s in cfg.data.mixture.specs()}
    name = cfg.eval_dataset or next(iter(specs))
    spec = specs.get(name)
    if spec is None:
        return None
    try:
        path = Path(spec.path) if spec.path else er.dataset_dir(cfg.data.data_dir, name)
        size = er.Info.read(path).source.get("image_size")
    except (DataError, OSError, ValueError):
        return None
    return int(size) if isinstance(size, int) and size > 0 else None


def is_complete(directory: Path) -> bool:
    """Whether ``directory`` is a finished policy directory (save_policy renames it into
    place only after writing both files, so their presence means it is whole)."""
    from gam_jax.policy.checkpoint import PARAMS_FILE, SPEC_FILE

    return (directory / SPEC_FILE).is_file() and (directory / PARAMS_FILE).is_file()


def remove_temporaries(workdir: Path) -> list[Path]:
    """Removes the ``.policy_*`` temporaries a killed run left; returns them. Call it only
    when no policy is being written (at the start of a run, on process 0)."""
    gone = [d for d in Path(workdir).glob(f".{PREFIX}*") if d.is_dir()]
    for d in gone:
        shutil.rmtree(d, ignore_errors=True)
    return gone


def prune(workdir: Path, keep_steps: set[int]) -> None:
    """Removes the policy directories whose step is not in ``keep_steps``."""
    for d in Path(workdir).glob(f"{PREFIX}*"):
        step = step_of_dir(d)
        if step is not None and step not in keep_steps:
            shutil.rmtree(d, ignore_errors=True)
