"""Converts a TFRecord RLDS dataset into episode records (needs TensorFlow; run once).

Each episode goes through the tf.data path's own reading and standardisation
(:func:`gam_jax.data.rlds.standardize_episode` with the dataset's registry entry), so
the Grain backend reads exactly the trajectories the tf.data backend builds its samples
from. Output shard ``k`` of a split holds source episodes ``[k E, (k + 1) E)`` in
order (``E = episodes_per_shard``): a re-run skips committed shards and redoes a
partial one (see :mod:`gam_jax.data.arrayrecord_writer`).
"""

from __future__ import annotations

from pathlib import Path

from gam_jax.data import registry, rlds, stats
from gam_jax.data.arrayrecord_writer import EpisodeRecordWriter
from gam_jax.data.episode_record import Info


def convert(
    src: str | Path,
    out_root: str | Path,
    *,
    name: str | None = None,
    splits: tuple[str, ...] | None = None,
    episodes_per_shard: int = 256,
    overwrite: bool = False,
    progress: bool = True,
    stop_after_shards: int | None = None,
) -> Info | None:
    """Writes ``<out_root>/<name>/<version>/`` from the RLDS dataset directory ``src``.

    Args:
      src: a TFDS ``<name>/<version>`` directory.
      out_root: root of the episode-record datasets.
      name: registry name (default: ``src``'s parent directory name).
      splits: splits to convert (default: all the source has).
      episodes_per_shard: episodes per output shard.
      overwrite: rewrite an existing output.
      progress: a tqdm bar of episodes (already converted ones count as done).
      stop_after_shards: write at most this many new shards, then return None without
        finalising (for tests of resume; a real run leaves it None).

    Returns:
      The written dataset's :class:`Info` (None when stopped early).
    """
    from tqdm.auto import tqdm

    from gam_jax.data.tf_setup import graph_fn

    src = Path(src)
    name = name or src.parent.name
    if episodes_per_shard < 1:
        raise ValueError(f"episodes_per_shard must be >= 1, got {episodes_per_shard}")
    entry = registry.get(name)
    first = rlds.open_dataset(entry, src, "train" if splits is None else splits[0])
    splits = tuple(splits or sorted(first.builder.info.splits))
    writer = EpisodeRecordWriter(
        out_root,
        name,
        version=src.name,
        image_keys=first.image_keys,
        depth_keys=first.depth_keys,
        source={"path": str(src), "stats_hash": stats.stats_hash(first), "registry": name},
        overwrite=overwrite,
    )
    num_shards, written = {}, 0
    for split in splits:
        opened = first if split == splits[0] else rlds.open_dataset(entry, src, split)
        n = opened.num_episodes(split)
        shards = -(-n // episodes_per_shard)
        num_shards[split] = shards
        done = [k for k in range(shards) if writer.shard_done(split, k)]
        bar = tqdm(
            total=n,
            initial=sum(min(episodes_per_shard, n - k * episodes_per_shard) for k in done),
            desc=f"{name} {split} -> ArrayRecord",
            unit="ep",
            disable=not progress,
        )
        for k in range(shards):
            if k in done:
                continue
            if stop_after_shards is not None and written >= stop_after_shards:
                bar.close()
                return None
            a, b = k * episodes_per_shard, min(n, (k + 1) * episodes_per_shard)
            ds = rlds.read_episodes(opened, f"{split}[{a}:{b}]").map(
                graph_fn(lambda ep, o=opened: rlds.standardize_episode(o, ep, 0))
            )
            with writer.shard(split, k) as sh:
                for traj in ds.as_numpy_iterator():
                    sh.add(traj["episode"].decode(), traj)
                    bar.update(1)
            written += 1
        bar.close()
    return writer.finalize(num_shards)
