"""Converts a TFRecord RLDS dataset into episode records in ArrayRecord (Grain backend).

    python launch/convert_arrayrecord.py \\
        --src ~/tensorflow_datasets/bridge_dataset/1.0.0 --out ~/gam_arrayrecord

writes ``<out>/bridge_dataset/1.0.0/`` (``gam_episodes.json`` and
``bridge_dataset-<split>.array_record-XXXXX-of-NNNNN``), read by
``DataConfig(backend="grain", data_dir=<out>)`` without TensorFlow. Needs TensorFlow
itself (it runs the registry's standardisation). Re-running an interrupted command
resumes: committed shards are skipped, a partly written one is redone.
"""

from __future__ import annotations

import dataclasses

import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    """Converts one RLDS dataset (TFRecord shards) into episode records."""

    src: str
    """The TFDS ``<name>/<version>`` directory to convert."""
    out: str = "~/gam_arrayrecord"
    """Root of the episode-record datasets."""
    name: str | None = None
    """Registry name of the dataset (default: the parent directory name of ``src``)."""
    splits: tuple[str, ...] | None = None
    """Splits to convert (default: every split of the source)."""
    episodes_per_shard: int = 256
    """Episodes per output shard (the unit of resume)."""
    overwrite: bool = False
    """Rewrite an existing output."""


def main(args: Args) -> int:
    import os

    from gam_jax.data.to_arrayrecord import convert

    info = convert(
        os.path.expanduser(args.src),
        os.path.expanduser(args.out),
        name=args.name,
        splits=args.splits,
        episodes_per_shard=args.episodes_per_shard,
        overwrite=args.overwrite,
    )
    for split, s in info.splits.items():
        print(
            f"{info.name} {split}: {s.num_episodes} episodes, {sum(s.num_steps)} steps, "
            f"{len(s.shards)} shards"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(tyro.cli(Args, description=__doc__)))
