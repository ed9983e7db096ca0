"""Convert robomimic / MimicGen HDF5 files to sim-layout RLDS with re-rendered depth.

    python launch/convert_mimicgen.py --inputs /data/mimicgen/core/stack_d0.hdf5 \
        --out /data/rlds --name mimicgen_stack_d0

Several files (or directories of ``*.hdf5``) go into one dataset. Re-running the same
command resumes an interrupted conversion. ``--convert.*`` flags are
:class:`gam_jax.data.converters.mimicgen.MimicGenConfig` (``--help`` lists them). The
summary is printed and saved as ``conversion.json`` next to the data.
"""

from __future__ import annotations

import dataclasses
import logging

from gam_jax.data.converters import common, mimicgen
from gam_jax.utils import cli


@dataclasses.dataclass(frozen=True)
class Args:
    inputs: tuple[str, ...]
    """HDF5 files or directories of them."""
    out: str
    """Output data directory (the dataset goes to <out>/<name>/1.0.0)."""
    name: str
    """Dataset name: lowercase letters, digits and _."""
    convert: mimicgen.MimicGenConfig = mimicgen.MimicGenConfig()
    overwrite: bool = False
    """Delete an existing dataset of that name first (otherwise a partial one resumes)."""
    arrayrecord: str | None = None
    """Also write the dataset as episode records in ArrayRecord under this root (the grain
    data backend's format, gam_jax.data.to_arrayrecord); resumable."""


def main(args: Args) -> dict:
    with cli.user_errors():  # the inputs named: missing, not HDF5, a bad name
        summary = mimicgen.convert(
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
