"""Export a GAM checkpoint for PyTorch tools.

    python launch/export.py runs/gam/policy_20000 --format torch --out exports/gam_torch
    python launch/export.py runs/gam --format da3 --out exports/da3 \
        --da3-extras /ckpt/DA3-GIANT                # newest policy_STEP of a run directory
    python launch/export.py gam_stage2.pt --format gam-reference --out exports/ref \
        --allow-pickle --dtype bfloat16

CHECKPOINT: a policy directory (``save_policy``; the trainer writes ``RUN_DIR/policy_STEP``
beside every checkpoint), a run directory (its newest ``policy_STEP``), or a reference
GAM ``.pt``. Formats:

* ``da3``: ``model.safetensors`` (hub layout, ``model.`` keys) + ``config.json``, loadable with
  ``depth_anything_3.api.DepthAnything3.from_pretrained(OUT)``;
* ``gam-reference``: ``checkpoint.pt`` in the reference training-checkpoint layout;
* ``torch``: ``model.safetensors`` + ``config.json`` for ``gam_jax.export.torch_runtime``
  (also copied into ``OUT/gam_torch``).

Every export writes ``normalization.json`` and ``manifest.json`` (source, step, config,
parameter count, dtype, sha256 of every file). OUT is never replaced without
``--overwrite``; bfloat16 only with ``--dtype bfloat16``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path
from typing import Annotated, Literal

import tyro

from gam_jax.export import api
from gam_jax.utils import cli


@dataclasses.dataclass(frozen=True)
class Args:
    checkpoint: Annotated[Path, tyro.conf.Positional]
    """Policy directory, run directory (newest policy_STEP) or reference .pt."""
    format: Literal["da3", "gam-reference", "torch"]
    """Export format."""
    out: Path
    """Export directory (must not exist unless --overwrite)."""
    dtype: Literal["float32", "bfloat16"] = "float32"
    """Tensor dtype of the export (float32 round-trips bit-exactly)."""
    overwrite: bool = False
    """Replace OUT if it exists."""
    da3_extras: str | None = None
    """DA3 checkpoint (hub dir/file, .pth) to take the camera encoder/decoder from, so the
    da3 export loads strictly into the full DA3 network."""
    use_ema: bool = False
    """Reference .pt only: export the EMA weights."""
    stats_key: str | None = None
    """Reference .pt only: dataset key of the normalisers (default: their default_key)."""
    allow_pickle: bool = False
    """Reference .pt only: let torch.load run the pickle's code (trusted files only)."""


def main(args: Args) -> int:
    t0 = time.time()
    with cli.user_errors():  # reading the checkpoint named and writing --out
        manifest = api.export(
            args.checkpoint,
            args.format,
            args.out,
            dtype=args.dtype,
            overwrite=args.overwrite,
            use_ema=args.use_ema,
            stats_key=args.stats_key,
            allow_pickle=args.allow_pickle,
            da3_extras=args.da3_extras,
        )
    size = sum(f["bytes"] for f in manifest["files"].values())
    print(
        f"{manifest['export_format']} export of {manifest['source']} (step {manifest['step']}): "
        f"{manifest['param_count']:,} params in {manifest['tensor_count']} tensors, "
        f"{manifest['dtype']}, {len(manifest['files'])} files, {size / 2**20:.1f} MiB -> "
        f"{args.out} ({time.time() - t0:.1f} s)"
    )
    if manifest["missing_groups"]:
        print(
            f"note: no {manifest['missing_groups']} tensors (gam_jax does not model them); "
            "pass --da3-extras DA3_CHECKPOINT for a strict load of the whole DA3 network"
        )
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cli.run(main, Args, description=__doc__)
