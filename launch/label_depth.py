"""Teacher depth: write a copy of an RLDS dataset with DA3 depth for its frames.

    python launch/label_depth.py --src /data/rlds/bridge_dataset/1.0.0 --out /data/rlds_depth \
        --label.checkpoint depth-anything/DA3-GIANT --label.images image_0

The copy keeps the source's name and version under ``--out`` (so a registry entry only
changes its data directory). Sim-layout datasets get ``depth_external``/``depth_wrist``
filled where ``has_depth`` is False; other layouts get ``observation/depth_<image>``.
Runs on every local accelerator (batch sharded); with several JAX processes (call
``jax.distributed.initialize`` first, ``--distributed``) each takes its share of the
shards and process 0 finalises. Re-running resumes at the first unfinished shard.
``--label.*`` flags are :class:`gam_jax.data.converters.teacher_depth.LabelConfig`.
"""

from __future__ import annotations

import dataclasses
import logging

from gam_jax.data.converters import common, teacher_depth
from gam_jax.utils import cli


@dataclasses.dataclass(frozen=True)
class Args:
    src: str
    """The source dataset directory (<root>/<name>/<version>)."""
    out: str
    """Output data directory."""
    label: teacher_depth.LabelConfig
    name: str | None = None
    """Output dataset name (default: the source's)."""
    overwrite: bool = False
    """Delete an existing output dataset first (otherwise a partial one resumes)."""
    distributed: bool = False
    """Call jax.distributed.initialize() (multi-host runs)."""
    arrayrecord: str | None = None
    """Also write the dataset as episode records in ArrayRecord under this root (the grain
    data backend's format, gam_jax.data.to_arrayrecord); resumable."""


def main(args: Args) -> dict:
    if args.distributed:
        import jax

        jax.distributed.initialize()
    with cli.user_errors():  # the source named: missing, not RLDS; a bad checkpoint
        summary = teacher_depth.label_dataset(
            args.src, args.out, args.label, name=args.name, overwrite=args.overwrite
        )
    text = common.save_summary(summary, args, name="labelling.json")
    print(text)
    if args.arrayrecord:
        from gam_jax.data.to_arrayrecord import convert

        convert(summary["dir"], args.arrayrecord, overwrite=args.overwrite)
    return summary


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cli.run(main, Args, description=__doc__)
