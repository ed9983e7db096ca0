"""Convert RoboCasa365 LeRobot datasets (parquet + mp4) to sim-layout RLDS.

    python launch/convert_robocasa.py --inputs /data/robocasa/v1.0/pretrain/atomic/*/*/lerobot \
        --out /data/rlds --name robocasa365

Several LeRobot directories go into one dataset; depth is re-rendered from ``extras/``
when the model XML and its assets are there (else left to the teacher). Re-running the
same command resumes an interrupted conversion. ``--convert.*`` flags are
:class:`gam_jax.data.converters.robocasa.RoboCasaConfig` (``--help`` lists them). The
summary is printed and saved as ``conversion.json`` next to the data.
"""

from __future__ import annotations

import dataclasses
import logging

from gam_jax.data.converters import common, robocasa
from gam_jax.utils import cli


@dataclasses.dataclass(frozen=True)
class Args:
    inputs: tuple[str, ...]
    """LeRobot dataset directories (with meta/info.json)."""
    out: str
    """Output data directory (the dataset goes to <out>/<name>/1.0.0)."""
    name: str
    """Dataset name: lowercase letters, digits and _."""
    convert: robocasa.RoboCasaConfig = robocasa.RoboCasaConfig()
    overwrite: bool = False
    """Delete an existing dataset of that name first (otherwise a partial one resumes)."""
    arrayrecord: str | None = None
    """Also write the dataset as episode records in ArrayRecord under this root (the grain
    data backend's format, gam_jax.data.to_arrayrecord); resumable."""


def main(args: Args) -> dict:
    with cli.user_errors():  # the inputs named: missing, not LeRobot, a bad name
        summary = robocasa.convert(
            args.inputs, args.out, args.name, args.convert, overwrite=args.overwrite
        )
    print(common.save_summary(summary, args))
    if args.arrayrecord:
        from gam_jax.data.to_arrayrecord import convert

        convert(summary["dir"], args.arrayrecord, overwrite=args.overwrite)
    return summary


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cli.run(main, Args, description=__doc__)
