"""The Grain backend: episode records in ArrayRecord -> canonical samples, no TensorFlow.

The same samples as :mod:`gam_jax.data.pipeline`, built from the same pieces: the
registry entry's group and weight, the size-balanced mixture weights
(:func:`gam_jax.data.mixture.sampling_weights`), the q01/q99 normalisation
(:func:`gam_jax.data.stats.normalize`), the window geometry (:mod:`window_np`, the
twin of ``window``) and the decoding and augmentation (:mod:`decode_np`). The
trajectories themselves were standardised by the tf.data path's own code when the
dataset was converted (:mod:`gam_jax.data.to_arrayrecord`).

The graph, per dataset: an index table of (episode, sample) pairs of this process's
episodes (the ones ``tfds.even_splits`` gives the tf.data path) -> global shuffle,
reshuffled each epoch (``MapDataset.shuffle`` then ``repeat``) -> read the episode record, normalise, window. The datasets are mixed by
their probabilities (``MapDataset.mix``), then each sample is decoded and augmented
with a generator seeded by (seed, process, position) (``random_map``). Everything is
a function of the position in the stream, so the iterator state is a few integers and
a resume is exact (:class:`gam_jax.data.grain_loader.GrainLoader`). Evaluation
(``train=False``) reads every sample once, dataset after dataset, in order.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
from pathlib import Path

import numpy as np

from gam_jax.data import decode_np, registry, window_np
from gam_jax.data import episode_record as er
from gam_jax.data import stats as st
from gam_jax.data.config import DataConfig
from gam_jax.data.errors import DataError
from gam_jax.data.mixture import sampling_weights
from gam_jax.data.pipeline import derive_seed  # costs no TensorFlow: it imports it lazily
from gam_jax.data.registry import DatasetEntry

log = logging.getLogger(__name__)


@dataclasses.dataclass
class GrainSource:
    """One episode-record dataset of the mixture, with its statistics and probability."""

    entry: DatasetEntry
    path: Path
    info: er.Info
    split: er.SplitInfo
    stats: st.DatasetStats
    dataset_id: int
    probability: float

    @property
    def name(self) -> str:
        return self.entry.name

    def shard_paths(self) -> list[str]:
        return [str(self.path / s) for s in self.split.shards]


def _split(info: er.Info, split: str, path: Path) -> er.SplitInfo:
    if "[" in split:
        raise DataError(
            f"the grain backend reads whole splits; got {split!r} (write the slice as its own "
            "split when converting, or use backend='tfds')",
            dataset=info.name,
        )
    if split not in info.splits:
        raise DataError(
            f"no split {split!r} in {path} (splits: {sorted(info.splits)})", dataset=info.name
        )
    s = info.splits[split]
    if s.num_episodes == 0:
        raise DataError(f"split {split!r} of {path} is empty (0 episodes)", dataset=info.name)
    for f in s.shards:
        if not (path / f).is_file():
            raise DataError(
                f"shard {path / f} listed in {er.INFO_FILE} is missing", dataset=info.name
            )
    return s


def open_sources(
    cfg: DataConfig, stats_override: dict[str, st.DatasetStats] | None = None
) -> list[GrainSource]:
    """Opens every dataset of the mixture (``cfg.data_dir`` holds episode records)."""
    mix = cfg.mixture
    found = []
    for spec in mix.specs():
        entry = registry.get(spec.name)
        if spec.weight is not None:
            entry = dataclasses.replace(entry, weight=spec.weight)
        path = Path(spec.path) if spec.path else er.dataset_dir(cfg.data_dir, entry.name)
        info = er.Info.read(path)
        split = _split(info, mix.split, path)
        if stats_override is not None and entry.name in stats_override:
            stats = stats_override[entry.name]
        elif split.stats is None:
            raise DataError(
                f"split {mix.split!r} of {path} has no usable episode to take statistics from",
                dataset=entry.name,
            )
        else:
            stats = st.DatasetStats.from_dict(split.stats)
        found.append((entry, path, info, split, stats))
    probs = sampling_weights(
        [e.name for e, *_ in found],
        [e.group for e, *_ in found],
        [e.weight for e, *_ in found],
        [s.num_transitions for *_, s in found],
        mix.group_weights(),
        size_balance=mix.size_balance,
    )
    return [
        GrainSource(*f, dataset_id=i, probability=p)
        for i, (f, p) in enumerate(zip(found, probs, strict=True))
    ]


def episode_range(n: int, process_index: int, process_count: int, name: str) -> tuple[int, int]:
    """[lo, hi) episodes of this process: the split ``tfds.even_splits`` makes for the
    tf.data path (near-equal contiguous parts, the remainder to the first processes)."""
    if process_count > n:
        raise DataError(
            f"split has {n} episodes, fewer than the {process_count} processes that each need "
            "their own",
            dataset=name,
        )
    per, extra = divmod(n, process_count)
    lo = per * process_index + min(process_index, extra)
    return lo, lo + per + (process_index < extra)


class IndexTable:
    """(episode record index, sample within the episode) of every sample, as a
    random-access sequence (the source of one dataset's Grain graph)."""

    def __init__(self, src: GrainSource, cfg: DataConfig, lo: int, hi: int):
        eps, ks = [], []
        for e in range(lo, hi):
            n = window_np.num_samples(src.split.num_steps[e], src.split.problem[e], cfg.window)
            eps.append(np.full(n, e, np.int64))
            ks.append(np.arange(n, dtype=np.int64))
        self.episode = np.concatenate(eps)
        self.k = np.concatenate(ks)

    def __len__(self) -> int:
        return len(self.episode)

    def __getitem__(self, i):
        return int(self.episode[i]), int(self.k[i])


class LoadWindow:
    """(episode, k) -> the encoded, normalised window ``k`` of that episode.

    Keeps the last few decoded records: consecutive samples of one episode (evaluation)
    read it once.
    """

    def __init__(self, src: GrainSource, cfg: DataConfig, cache: int = 4):
        self.paths, self.name, self.dataset_id = src.shard_paths(), src.name, src.dataset_id
        self.stats, self.window = src.stats, cfg.window
        self._source = None
        self._cache: collections.OrderedDict = collections.OrderedDict()
        self._cache_size = cache

    def __getstate__(self):  # worker processes open their own readers
        d = dict(self.__dict__)
        d["_source"], d["_cache"] = None, collections.OrderedDict()
        return d

    def trajectory(self, e: int) -> dict:
        if e in self._cache:
            self._cache.move_to_end(e)
            return self._cache[e]
        if self._source is None:
            from grain.sources import ArrayRecordDataSource

            self._source = ArrayRecordDataSource(self.paths)
        traj = er.decode(self._source[e], where=f"dataset {self.name!r} episode record {e}")
        traj["action"] = st.normalize(traj["action"], self.stats, "action")
        traj["proprio"] = st.normalize(traj["proprio"], self.stats, "proprio")
        self._cache[e] = traj
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return traj

    def __call__(self, ek) -> dict:
        e, k = ek
        s = window_np.sample(self.trajectory(e), k, self.window)
        s["dataset_id"] = self.dataset_id
        return s


class Decode:
    """Encoded window -> canonical sample (:func:`decode_np.decode_sample`)."""

    def __init__(self, cfg: DataConfig, sources: list[GrainSource], with_depth: bool):
        self.cfg, self.with_depth = cfg, with_depth
        self.keys = [(tuple(s.info.image_keys), tuple(s.info.depth_keys)) for s in sources]

    def __call__(self, s: dict, rng: np.random.Generator | None = None) -> dict:
        image_keys, depth_keys = self.keys[int(s["dataset_id"])]
        return decode_np.decode_sample(
            s,
            self.cfg,
            with_depth=self.with_depth,
            image_keys=image_keys,
            depth_keys=depth_keys,
            rng=rng,
        )


class SourcesMixin:
    """``names`` and ``stats()`` of a built pipeline over ``self.sources`` (GrainSource)."""

    sources: list[GrainSource]

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.sources]

    def stats(self) -> dict[str, st.DatasetStats]:
        return {s.name: s.stats for s in self.sources}


@dataclasses.dataclass
class GrainPipeline(SourcesMixin):
    """A built Grain graph (``dataset``: a ``grain.MapDataset`` of canonical samples)."""

    cfg: DataConfig
    sources: list[GrainSource]
    dataset: object
    with_depth: bool
    process_index: int
    process_count: int
    seed: int


def build(
    cfg: DataConfig,
    *,
    process_index: int | None = None,
    process_count: int | None = None,
    stats_override: dict[str, st.DatasetStats] | None = None,
    seed: int | None = None,
    sources: list[GrainSource] | None = None,
    progress: bool = True,  # accepted for the tf.data build's signature; nothing to show
) -> GrainPipeline:
    """This process's Grain graph of canonical samples (``pipeline.build``'s contract).

    ``process_index`` / ``process_count`` default to JAX's (``grain.sharding.
    ShardByJaxProcess``): each process reads its own episodes of every dataset.
    """
    import grain

    if process_index is None or process_count is None:
        opts = grain.sharding.ShardByJaxProcess()
        process_index, process_count = opts.shard_index, opts.shard_count
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index {process_index} not in [0, {process_count})")
    seed = cfg.seed if seed is None else seed
    if sources is None:
        sources = open_sources(cfg, stats_override)
    has_depth = any(s.info.has_depth for s in sources)
    with_depth = cfg.depth == "always" or (cfg.depth == "auto" and has_depth)
    streams = []
    for src in sources:
        lo, hi = episode_range(src.split.num_episodes, process_index, process_count, src.name)
        ds = grain.MapDataset.source(IndexTable(src, cfg, lo, hi))
        if cfg.train:
            ds = ds.shuffle(seed=derive_seed(seed, process_index, src.name)).repeat()
        streams.append(ds.map(LoadWindow(src, cfg)))
    if len(streams) == 1:
        ds = streams[0]
    elif cfg.train:
        ds = grain.MapDataset.mix(streams, [s.probability for s in sources])
    else:
        ds = grain.MapDataset.concatenate(streams)
    decode = Decode(cfg, sources, with_depth)
    if cfg.train:
        ds = ds.random_map(decode, seed=derive_seed(seed, process_index, "augment"))
    else:
        ds = ds.map(decode)
    return GrainPipeline(cfg, sources, ds, with_depth, process_index, process_count, seed)


def stack_samples(samples: list[dict]) -> dict:
    """n canonical samples -> one group: each numpy value stacked to (n, ...), any other
    value (bytes) kept as a length-n list. What a Grain worker sends to the loading
    process in one transfer (a few shared-memory blocks for the group instead of one per
    array of every sample: the per-element cost of ``mp_prefetch``)."""
    return {
        k: np.stack([s[k] for s in samples])
        if isinstance(samples[0][k], (np.ndarray, np.generic))
        else [s[k] for s in samples]
        for k in samples[0]
    }


def unstack_samples(group: dict) -> list[dict]:
    """The inverse of :func:`stack_samples`: the group's samples, in order (their arrays
    are views of the group's)."""
    n = len(next(iter(group.values())))
    return [{k: v[i] for k, v in group.items()} for i in range(n)]


class GroupOf:
    """Group index ``k`` -> :func:`stack_samples` of samples ``[k g, (k + 1) g)`` of a
    ``MapDataset`` (the last group of a finite one may be shorter)."""

    def __init__(self, dataset, g: int):
        self.dataset, self.g, self.n = dataset, g, len(dataset)

    def __call__(self, k: int) -> dict:
        lo = k * self.g
        return stack_samples([self.dataset[i] for i in range(lo, min(lo + self.g, self.n))])


def grouped(dataset, g: int):
    """The ``MapDataset`` of groups of ``g`` consecutive samples of ``dataset``. Not
    ``MapDataset.batch``: its length is computed in floats, which overflows for an endless
    (``repeat``-ed, length ``sys.maxsize``) stream when ``g`` is 1."""
    import grain

    return grain.MapDataset.range(-(-len(dataset) // g)).map(GroupOf(dataset, g))
