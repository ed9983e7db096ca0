"""Configs of the data pipeline (frozen dataclasses, tyro-overridable).

Datasets are named by strings so they stay easy to give on the command line:
``"name"``, ``"name:weight"``, ``"name@/path/to/name/version"`` or
``"name:weight@/path"``; a weight here replaces the registry entry's relative weight.
"""

from __future__ import annotations

import dataclasses

from gam_jax.data.augment import AugmentConfig
from gam_jax.data.registry import MAGIC_SOUP_PLUS_MINUS
from gam_jax.data.window import WindowConfig

ON_BAD = ("error", "skip")
BACKENDS = ("tfds", "grain", "device")
# The backends that read our episode records in ArrayRecord (no TensorFlow).
RECORD_BACKENDS = ("grain", "device")
DEPTH = ("auto", "always", "never")


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """One dataset of a mixture, parsed from ``"name[:weight][@path]"``."""

    name: str
    weight: float | None = None
    path: str | None = None

    @classmethod
    def parse(cls, text: str, where: str = "datasets") -> DatasetSpec:
        body, _, path = text.partition("@")
        name, _, weight = body.partition(":")
        if not name:
            raise ValueError(f"{where}: empty dataset name in {text!r}")
        w = None
        if weight:
            try:
                w = float(weight)
            except ValueError:
                raise ValueError(
                    f"{where}: weight {weight!r} of {name!r} is not a number"
                ) from None
            if w < 0:
                raise ValueError(f"{where}: weight of {name!r} must be >= 0, got {w}")
        return cls(name=name, weight=w, path=path or None)


@dataclasses.dataclass(frozen=True)
class MixtureConfig:
    """Which datasets, and how often each is sampled.

    A group's probability is its weight normalised over the groups that have datasets
    in the mixture; inside a group a dataset's share is proportional to its relative
    weight times its number of transitions (``size_balance``).
    """

    datasets: tuple[str, ...] = MAGIC_SOUP_PLUS_MINUS
    oxe_weight: float = 0.72
    mimicgen_weight: float = 0.18
    robocasa365_weight: float = 0.10
    gam_sim_weight: float = 0.0
    size_balance: bool = True
    split: str = "train"

    def __post_init__(self):
        if not self.datasets:
            raise ValueError("MixtureConfig.datasets is empty")
        specs = self.specs()
        names = [s.name for s in specs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"MixtureConfig.datasets lists {dup} more than once")
        for g, w in self.group_weights().items():
            if w < 0:
                raise ValueError(f"MixtureConfig.{g}_weight must be >= 0, got {w}")

    def specs(self) -> tuple[DatasetSpec, ...]:
        return tuple(
            DatasetSpec.parse(s, f"MixtureConfig.datasets[{i}]")
            for i, s in enumerate(self.datasets)
        )

    def group_weights(self) -> dict[str, float]:
        return {
            "oxe": self.oxe_weight,
            "mimicgen": self.mimicgen_weight,
            "robocasa365": self.robocasa365_weight,
            "gam_sim": self.gam_sim_weight,
        }


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """The whole host-side pipeline of one process.

    Attributes:
      data_dir: root holding ``<name>/<version>/`` dataset directories.
      train: endless, shuffled stream with training augmentation; False: one pass in
        order with evaluation preprocessing (centre crop).
      batch_size: samples per batch of this process (global batch / process count).
      shuffle_buffer: samples (frames still encoded) in the buffer after mixing.
      episode_buffer: episodes per dataset shuffled before windowing.
      interleave: episodes per dataset windowed at once (mixes samples of episodes).
      deterministic: same seed, same batches, and exact iterator checkpoints (slower:
        parallel maps keep their order).
      resume: ``"exact"`` restores an iterator checkpoint (holds the shuffle buffer);
        ``"reseed"`` restarts with a seed derived from (seed, step, process).
      on_bad: ``"error"`` raises on a bad episode or frame; ``"skip"`` drops it,
        counted and logged.
      skip_corrupt: a TFRecord shard that cannot be read (cut short, corrupt bytes) is
        an error naming dataset, file and byte offset; True leaves out the rest of that
        shard with a warning naming the file, and training goes on.
      depth: ``"auto"`` emits depth keys when any dataset has depth keys.
      stats_dir: cache of normalisation statistics (default ~/.cache/gam_jax/...).
      parallel: parallel calls per map (-1: tf.data autotune); with the grain backend,
        reader threads (-1: Grain's default).
      backend: ``"tfds"``, the tf.data graph over TFRecord RLDS (needs TensorFlow), or
        ``"grain"``, Grain over our episode records in ArrayRecord
        (``launch/convert_arrayrecord.py``; no TensorFlow; ``data_dir`` then holds the
        converted datasets), or ``"device"``, the same episode records decoded once into
        accelerator memory and cropped and resized inside ``jit`` (a dataset that fits
        there, one process, needs ``augment.on_device``: :mod:`gam_jax.data.device_loader`).
        Same samples; see docs/data.md for which to use when.
      grain_workers: with the grain backend, worker processes that decode and augment
        (0: in the loading process's threads); with the device backend, above 1, the
        processes that decode the episodes once at start-up (else threads).
      grain_group: with grain workers, consecutive samples a worker stacks and sends to
        the loading process in one transfer (the per-transfer cost in the loading
        process is paid once per group; same samples, same order for any value).
      holdout: with the device backend, the fraction of each dataset's episodes kept out
        of training (drawn from ``seed``; at least one per dataset when above 0); the
        trainer logs the loss on their windows (``holdout/*``, ``LogConfig.holdout_every``):
        a training loss far below it means memorised episodes. 0: off (every episode
        trains, the sampling is the grain backend's sample for sample).
    """

    mixture: MixtureConfig = dataclasses.field(default_factory=MixtureConfig)
    window: WindowConfig = dataclasses.field(default_factory=WindowConfig)
    augment: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)
    data_dir: str = "~/tensorflow_datasets"
    train: bool = True
    batch_size: int = 32
    shuffle_buffer: int = 10_000
    episode_buffer: int = 8
    interleave: int = 8
    seed: int = 0
    deterministic: bool = False
    resume: str = "exact"
    on_bad: str = "error"
    skip_corrupt: bool = False
    depth: str = "auto"
    stats_dir: str | None = None
    parallel: int = -1
    prefetch: int = 2
    backend: str = "tfds"
    grain_workers: int = 0
    grain_group: int = 16
    holdout: float = 0.0

    @property
    def reads_episode_records(self) -> bool:
        """Whether the backend reads episode records (ArrayRecord), not TFRecord RLDS."""
        return self.backend in RECORD_BACKENDS

    def __post_init__(self):
        if self.batch_size < 1:
            raise ValueError(f"DataConfig.batch_size must be >= 1, got {self.batch_size}")
        for f in ("shuffle_buffer", "episode_buffer", "interleave"):
            if getattr(self, f) < 1:
                raise ValueError(f"DataConfig.{f} must be >= 1, got {getattr(self, f)}")
        if self.on_bad not in ON_BAD:
            raise ValueError(f"DataConfig.on_bad must be one of {ON_BAD}, got {self.on_bad!r}")
        if self.depth not in DEPTH:
            raise ValueError(f"DataConfig.depth must be one of {DEPTH}, got {self.depth!r}")
        if self.resume not in ("exact", "reseed"):
            raise ValueError(f"DataConfig.resume must be 'exact' or 'reseed', got {self.resume!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"DataConfig.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "device" and not self.augment.on_device:
            raise ValueError(
                "DataConfig.backend='device' leaves rotation and colour jitter to the train "
                "step: set augment.on_device=True (--data.augment.on-device)"
            )
        if self.grain_workers < 0:
            raise ValueError(f"DataConfig.grain_workers must be >= 0, got {self.grain_workers}")
        if not 0.0 <= self.holdout < 0.5:
            raise ValueError(f"DataConfig.holdout must be in [0, 0.5), got {self.holdout}")
        if self.holdout > 0 and self.backend != "device":
            raise ValueError(
                f"DataConfig.holdout={self.holdout} needs backend='device' "
                f"(--data.backend device), not {self.backend!r}"
            )
        if self.grain_group < 1:
            raise ValueError(f"DataConfig.grain_group must be >= 1, got {self.grain_group}")
        if self.parallel == 0 or self.parallel < -1:
            raise ValueError(
                f"DataConfig.parallel must be -1 (autotune) or >= 1, got {self.parallel}"
            )
