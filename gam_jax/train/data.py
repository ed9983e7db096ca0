"""The trainer's data: this process's loader of the RLDS mixture, or synthetic batches.

Each process loads ``batch_size / process_count`` samples per step from its own share of
every dataset (:func:`gam_jax.data.pipeline.build`). Resume follows ``DataConfig.resume``:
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
    """Random model-stage batches (with text instructions), a pure function of the step."""

    INSTRUCTIONS = (b"pick up the red cube", b"open the drawer", b"put the can on the plate")

    def __init__(self, cfg: TrainConfig, batch_size: int, process_index: int = 0, step: int = 0):
        self.cfg = cfg
        self.batch_size = batch_size
        self.process_index = process_index
        self.step = step
        self.names = ["synthetic"]

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        seed = (self.cfg.seed * 1_000_003 + self.step) * 131 + self.process_index
        b = random_batch(self.cfg.model, self.batch_size, seed=seed)
        b.pop("language_emb", None)
        b.pop("language_mask", None)
        rng = np.random.default_rng(seed)
        pick = rng.integers(0, len(self.INSTRUCTIONS), self.batch_size)
        b["language"] = np.array([self.INSTRUCTIONS[i] for i in pick], dtype=object)
        self.step += 1
        return b

    def stats(self) -> dict:
        return {}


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
        return SyntheticLoader(cfg, bs, process_index, step)
    from gam_jax.data.loader import Loader, loader_for_step
    from gam_jax.data.pipeline import build

    data_cfg = dataclasses.replace(cfg.data, batch_size=bs)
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


def loader_stats(loader) -> dict:
    """``{dataset name: DatasetStats}`` of a loader ({} for synthetic data)."""
    if isinstance(loader, SyntheticLoader):
        return {}
    return loader.pipeline.stats()
