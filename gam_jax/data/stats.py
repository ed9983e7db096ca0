"""q01/q99 normalisation statistics: computed from action/state tensors, cached as JSON.

Statistics never decode an image: they read the standardised ``action`` and
``proprio`` of every episode of a dataset's split. The cache file name holds a hash of
everything they depend on (dataset info and shard files, the registry entry, the
source of its standardisation code), so editing any of those recomputes them.

``DatasetStats`` round-trips through plain dicts (``to_dict`` / ``from_dict``) so the
trainer can save the statistics inside every checkpoint and inference denormalises
with the same numbers.

Normalisation (as the reference ``ActionNormalizer``, q01_q99 mode): action dims 0..5
and all proprio dims map ``x -> 2 (x - q01) / (q99 - q01 + eps) - 1`` without clipping;
the gripper action stays raw; dims with ``q99 - q01 < 1e-6`` pass through unchanged.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.data.errors import DataError

log = logging.getLogger(__name__)

STATS_VERSION = 1
EPS = 1e-8
CONSTANT = 1e-6
ACTION_NORM_DIMS = (True,) * 6 + (False,)  # the gripper stays raw
PROPRIO_NORM_DIMS = (True,) * 7
DEFAULT_CACHE = Path(os.environ.get("GAM_JAX_STATS_DIR", "~/.cache/gam_jax/dataset_stats"))


@dataclasses.dataclass(frozen=True)
class ArrayStats:
    """Per-dim statistics of one (N, 7) array; every field is a 7-tuple."""

    q01: tuple[float, ...]
    q99: tuple[float, ...]
    mean: tuple[float, ...]
    std: tuple[float, ...]
    min: tuple[float, ...]
    max: tuple[float, ...]

    @classmethod
    def of(cls, x: np.ndarray) -> ArrayStats:
        """Statistics of ``x`` (N, D), percentiles as ``np.percentile`` (linear)."""
        x = np.asarray(x, np.float64)

        def t(v):
            return tuple(float(a) for a in v)

        return cls(
            q01=t(np.percentile(x, 1, axis=0)),
            q99=t(np.percentile(x, 99, axis=0)),
            mean=t(x.mean(0)),
            std=t(x.std(0)),
            min=t(x.min(0)),
            max=t(x.max(0)),
        )


@dataclasses.dataclass(frozen=True)
class DatasetStats:
    """Normalisation statistics of one dataset."""

    name: str
    action: ArrayStats
    proprio: ArrayStats
    num_transitions: int
    num_episodes: int
    hash: str

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DatasetStats:
        try:
            return cls(
                name=d["name"],
                action=ArrayStats(**{k: tuple(v) for k, v in d["action"].items()}),
                proprio=ArrayStats(**{k: tuple(v) for k, v in d["proprio"].items()}),
                num_transitions=int(d["num_transitions"]),
                num_episodes=int(d["num_episodes"]),
                hash=d["hash"],
            )
        except (KeyError, TypeError) as e:
            raise ValueError(
                f"dataset statistics dict is malformed ({e}): keys {sorted(d)}"
            ) from None

    def affine(self, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """(scale, offset) with ``normalised = x * scale + offset`` for ``kind``."""
        s = self.action if kind == "action" else self.proprio
        dims = ACTION_NORM_DIMS if kind == "action" else PROPRIO_NORM_DIMS
        q01, q99 = np.asarray(s.q01, np.float64), np.asarray(s.q99, np.float64)
        on = np.asarray(dims) & (np.abs(q99 - q01) >= CONSTANT)
        scale = np.where(on, 2.0 / (q99 - q01 + EPS), 1.0)
        offset = np.where(on, -2.0 * q01 / (q99 - q01 + EPS) - 1.0, 0.0)
        return scale.astype(np.float32), offset.astype(np.float32)


def normalize(x: np.ndarray, stats: DatasetStats, kind: str) -> np.ndarray:
    """(..., 7) raw -> normalised, ``kind`` is ``"action"`` or ``"proprio"``."""
    scale, offset = stats.affine(kind)
    return (np.asarray(x, np.float32) * scale + offset).astype(np.float32)


def denormalize(x: np.ndarray, stats: DatasetStats, kind: str) -> np.ndarray:
    """Inverse of :func:`normalize`: (..., 7) normalised -> raw units."""
    scale, offset = stats.affine(kind)
    return ((np.asarray(x, np.float32) - offset) / scale).astype(np.float32)


def save_all(stats: dict[str, DatasetStats], path: str | Path) -> None:
    """Writes ``{name: stats}`` as one JSON file (atomically), e.g. into a checkpoint."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps({k: v.to_dict() for k, v in stats.items()}, indent=1) + "\n")
    tmp.replace(path)


def load_all(path: str | Path) -> dict[str, DatasetStats]:
    """Reads a file written by :func:`save_all`."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"statistics file not found: {path}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    return {k: DatasetStats.from_dict(v) for k, v in data.items()}


def stats_hash(opened) -> str:
    """Hash of what a dataset's statistics depend on (content, entry, code)."""
    from gam_jax.data import gripper, rlds, rotations
    from gam_jax.data.registry import canonical

    entry = opened.entry
    fields = {
        f.name: repr(getattr(entry, f.name))
        for f in dataclasses.fields(entry)
        if f.name not in ("standardize", "notes", "verified", "weight")
    }
    # The code between the raw tensors and the statistics. All of rlds.py, not just the two
    # entry points: their helpers (key lookup, nested-path writes) shape the tensors too,
    # and a stale cache would silently mis-normalise training, while a miss only costs one
    # read of the actions (no images).
    code = [inspect.getsource(inspect.getmodule(entry.standardize))]
    code += [inspect.getsource(m) for m in (canonical, gripper, rotations, rlds)]
    h = hashlib.sha256()
    for part in (
        str(STATS_VERSION),
        opened.fingerprint(),
        json.dumps(fields, sort_keys=True),
        *code,
    ):
        h.update(part.encode())
    return h.hexdigest()[:20]


def compute(opened, split: str = "train", *, progress: bool = True, shards=None) -> DatasetStats:
    """Statistics of ``opened``'s whole split from its action/proprio tensors.

    A corrupt shard raises DataError naming it, unless ``shards`` (an
    :class:`~gam_jax.data.rlds.ShardErrors` with ``skip``) lets reading go on past it.
    """
    from tqdm import tqdm

    from gam_jax.data import rlds
    from gam_jax.data.tf_setup import graph_fn, tf

    t = tf()
    shards = shards or rlds.ShardErrors([opened], split, skip=False)
    ds = rlds.read_episodes(opened, split, skip_corrupt=shards.skip)

    def actions_only(ep):
        std = rlds.standardize_episode(opened, ep, 0)
        return {k: std[k] for k in ("action", "proprio", "episode", "problem")}

    ds = ds.map(graph_fn(actions_only), num_parallel_calls=t.data.AUTOTUNE)
    acts, props, n_eps, excluded = [], [], 0, 0
    total = opened.num_episodes(split)
    for ep in tqdm(
        _read_on(ds.as_numpy_iterator(), shards),
        total=total,
        disable=not progress,
        desc=f"stats {opened.name}",
    ):
        n_eps += 1
        if ep["problem"]:
            # The loader reports (error) or counts (skip) this episode when it meets it;
            # here it only must not poison the statistics.
            excluded += 1
            log.warning(
                "statistics of %s leave out episode %s: %s",
                opened.name,
                ep["episode"].decode(),
                ep["problem"].decode(),
            )
            continue
        acts.append(ep["action"])
        props.append(ep["proprio"])
    if not acts:
        raise DataError(
            f"no usable transitions in split {split!r} ({excluded} of {n_eps} episodes "
            "unusable): cannot compute statistics",
            dataset=opened.name,
        )
    a, p = np.concatenate(acts), np.concatenate(props)
    return DatasetStats(
        name=opened.name,
        action=ArrayStats.of(a),
        proprio=ArrayStats.of(p),
        num_transitions=int(len(a)),
        num_episodes=n_eps,
        hash=stats_hash(opened),
    )


def _read_on(it, shards):
    """``it``'s items; corrupt-shard errors go to ``shards.handle`` (raise, or read on)."""
    while True:
        try:
            yield next(it)
        except StopIteration:
            return
        except shards.errors() as e:
            shards.handle(e)


def cached(
    opened,
    split: str = "train",
    *,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    skip_corrupt: bool = False,
) -> DatasetStats:
    """Statistics from ``cache_dir`` when the hash matches, else computed and cached
    (not when corrupt shards were skipped: once repaired, the files hash the same)."""
    cache = Path(cache_dir or DEFAULT_CACHE).expanduser()
    key = stats_hash(opened)
    split_tag = hashlib.sha256(split.encode()).hexdigest()[:6]
    path = cache / f"{opened.name}-{key}-{split_tag}.json"
    if path.is_file():
        try:
            got = DatasetStats.from_dict(json.loads(path.read_text()))
            if got.hash == key:
                return got
        except (ValueError, json.JSONDecodeError) as e:
            log.warning("ignoring unreadable statistics cache %s (%s)", path, e)
    from gam_jax.data import rlds

    shards = rlds.ShardErrors([opened], split, skip=skip_corrupt)
    stats = compute(opened, split, progress=progress, shards=shards)
    if shards.found:
        log.warning("statistics of %s left out corrupt shards; not cached", opened.name)
        return stats
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(stats.to_dict(), indent=1) + "\n")
    tmp.replace(path)
    log.info("wrote statistics of %s to %s", opened.name, path)
    return stats
