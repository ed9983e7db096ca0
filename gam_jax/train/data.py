"""The trainer's data: this process's loader of the RLDS mixture, or synthetic batches.

Each process loads ``batch_size / process_count`` samples per step from its own share of
every dataset, through the backend ``DataConfig.backend`` names: ``"tfds"``
(:func:`gam_jax.data.pipeline.build`, tf.data over TFRecord RLDS) or ``"grain"``
(:func:`gam_jax.data.grain_pipeline.build`, Grain over episode records in ArrayRecord,
no TensorFlow) or ``"device"`` (:mod:`gam_jax.data.device_loader`, those records decoded
once into accelerator memory); the loaders have the same interface and checkpoint the same way. Resume follows ``DataConfig.resume``:
``exact`` restores the iterator from the checkpoint, ``reseed`` rebuilds it from (seed,
step, process). The normalisation statistics come from the data's cache on a fresh start
and from the checkpoint on a resume, so a run never changes its normalisation midway.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from gam_jax.models.gam.synthetic import random_batch
from gam_jax.train.config import TrainConfig


class SyntheticLoader:
    """Random model-stage batches with text instructions, a pure function of the step.

    Every process draws the same global batch and keeps its own rows, so a run gives the
    same batches on any number of processes (the multi-process test relies on it).
    """

    INSTRUCTIONS = (b"pick up the red cube", b"open the drawer", b"put the can on the plate")

    def __init__(
        self,
        cfg: TrainConfig,
        batch_size: int,
        process_index: int = 0,
        step: int = 0,
        process_count: int = 1,
    ):
        self.cfg = cfg
        self.batch_size = batch_size
        self.process_index = process_index
        self.process_count = process_count
        self.step = step
        self.names = ["synthetic"]

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        seed = self.cfg.seed * 1_000_003 + self.step
        n = self.batch_size * self.process_count
        b = random_batch(self.cfg.model, n, seed=seed)
        b.pop("language_emb", None)
        b.pop("language_mask", None)
        pick = np.random.default_rng(seed).integers(0, len(self.INSTRUCTIONS), n)
        b["language"] = np.array([self.INSTRUCTIONS[i] for i in pick], dtype=object)
        rows = slice(
            self.process_index * self.batch_size, (self.process_index + 1) * self.batch_size
        )
        self.step += 1
        return {k: v[rows] for k, v in b.items()}


def step_inputs(host: dict, cfg: TrainConfig, language, sharding) -> dict:
    """A loader's batch as the train step takes it: the keys it reads
    (:func:`gam_jax.train.step.model_batch`), the instructions embedded by ``language``
    (when the model uses language), placed on the global ``sharding``. The trainer's batches
    and the held-out loss's (:mod:`gam_jax.train.holdout`) go through it alike."""
    from gam_jax.data.handoff import to_global
    from gam_jax.train.step import model_batch

    batch = model_batch(host, cfg.model)
    if language is not None:
        batch["language_emb"], batch["language_mask"] = language(host["language"])
    return to_global(batch, sharding)


def process_batch_size(cfg: TrainConfig, process_count: int) -> int:
    if cfg.batch_size % process_count:
        raise ValueError(
            f"TrainConfig.batch_size={cfg.batch_size} must be a multiple of the "
            f"{process_count} processes"
        )
    return cfg.batch_size // process_count


def make_loader(
    cfg: TrainConfig,
    step: int,
    *,
    process_index: int,
    process_count: int,
    stats_override: dict | None = None,
):
    """The loader positioned for a (re)start at ``step`` (exact mode: restore it after)."""
    bs = process_batch_size(cfg, process_count)
    if cfg.source == "synthetic":
        return SyntheticLoader(cfg, bs, process_index, step, process_count)
    data_cfg = dataclasses.replace(cfg.data, batch_size=bs)
    if data_cfg.backend == "device":
        from gam_jax.data.device_loader import DeviceLoader as Loader
        from gam_jax.data.device_loader import build, loader_for_step
    elif data_cfg.backend == "grain":
        from gam_jax.data.grain_loader import GrainLoader as Loader
        from gam_jax.data.grain_loader import loader_for_step
        from gam_jax.data.grain_pipeline import build
    else:
        from gam_jax.data.loader import Loader, loader_for_step
        from gam_jax.data.pipeline import build

    kw = dict(
        process_index=process_index,
        process_count=process_count,
        stats_override=stats_override,
        progress=process_index == 0,
    )
    if data_cfg.resume == "reseed":
        return loader_for_step(data_cfg, step, **kw)
    loader = Loader(build(data_cfg, **kw))
    loader.step = step
    return loader


def check_datasets(cfg: TrainConfig) -> None:
    """The mixture's datasets exist, open, and their groups have weights (DataError
    otherwise); cheap: metadata files only, no statistics. Through the backend that will
    read them: the tf.data check imports TensorFlow, which the grain backend must not."""
    if cfg.data.reads_episode_records:
        from gam_jax.data.grain_pipeline import open_sources

        open_sources(cfg.data)  # each dataset's gam_episodes.json (statistics included)
        return
    from gam_jax.data.pipeline import open_datasets

    open_datasets(cfg.data)


def loader_stats(loader) -> dict:
    """``{dataset name: DatasetStats}`` of a loader ({} for synthetic data)."""
    if isinstance(loader, SyntheticLoader):
        return {}
    return loader.pipeline.stats()
