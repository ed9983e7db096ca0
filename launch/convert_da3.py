"""Convert a DA3 checkpoint (hub file, .pt/.pth, Track4World, hub id) to a gam_jax params file.

    python launch/convert_da3.py --source /ckpt/DA3-GIANT --out da3_giant.safetensors
    python launch/convert_da3.py --source track4world_da3.pth --out /ckpt/da3_orbax \
        --param-dtype bfloat16

``--out`` ending in ``.safetensors`` writes one flat file (config in its metadata);
any other path becomes an orbax directory with ``config.json``. An existing ``--out`` is
refused unless ``--overwrite``. Load either with
``gam_jax.weights.params_io.load_params``; ``launch/demo.py --checkpoint`` takes both.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import time
from pathlib import Path
from typing import Literal

import jax
import numpy as np

from gam_jax.models.da3 import get_config
from gam_jax.utils import cli
from gam_jax.utils.config import to_dict
from gam_jax.weights import params_io
from gam_jax.weights.da3 import DEFAULT_IGNORE, load_da3


@dataclasses.dataclass(frozen=True)
class Args:
    source: str
    """Checkpoint file, directory holding one, or hub id (owner/name)."""
    out: Path
    """Output: *.safetensors file, or a directory for orbax."""
    config: str | None = None
    """DA3 preset; default: detected from the tensor shapes."""
    param_dtype: Literal["float32", "bfloat16", "float16"] = "float32"
    """Storage dtype of the backbone params (the head stays float32)."""
    ignore: tuple[str, ...] = DEFAULT_IGNORE
    """Checkpoint groups to skip (cam_enc, cam_dec, gs_head, gs_adapter)."""
    strict: bool = True
    """Fail on missing / unexpected / mis-shaped keys."""
    allow_pickle: bool = False
    """Let torch.load run the pickle's code (only for files you trust)."""
    overwrite: bool = False
    """Replace OUT if it exists."""


def main(args: Args) -> dict:
    t0 = time.time()
    # Refused before the (slow) read, as launch/export.py does.
    if args.out.exists() and not args.overwrite:
        raise cli.UserError(f"{args.out} exists; pass --overwrite to replace it")
    with cli.user_errors():  # reading the checkpoint named (missing, truncated, not DA3)
        params, name = load_da3(
            args.source,
            config=args.config,
            ignore=args.ignore,
            strict=args.strict,
            allow_pickle=args.allow_pickle,
            progress=True,
            param_dtype=args.param_dtype,
        )
        cfg = get_config(args.config or name, param_dtype=args.param_dtype)
    if args.out.is_dir() and args.out.suffix == ".safetensors":
        raise cli.UserError(f"{args.out} is a directory; remove it or name another --out")
    if args.out.is_dir() or args.out.is_file():  # --overwrite: a file may become a directory
        shutil.rmtree(args.out) if args.out.is_dir() else args.out.unlink()
    out = params_io.save_params(params, args.out, config=to_dict(cfg))
    count = lambda t: sum(int(np.prod(x.shape)) for x in jax.tree.leaves(t))
    dtypes = sorted({str(x.dtype) for x in jax.tree.leaves(params)})
    size = sum(
        f.stat().st_size for f in ([out] if out.is_file() else out.rglob("*")) if f.is_file()
    )
    summary = {
        "source": args.source,
        "config": cfg.name,
        "params_backbone": count(params["backbone"]),
        "params_head": count(params["head"]),
        "dtypes": dtypes,
        "out": str(out),
        "bytes": size,
        "seconds": round(time.time() - t0, 1),
    }
    print(
        f"DA3 {cfg.name}: backbone {summary['params_backbone']:,} + head "
        f"{summary['params_head']:,} params, dtype {'/'.join(dtypes)} -> {out} "
        f"({size / 2**20:.1f} MiB, {summary['seconds']} s)"
    )
    return summary


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cli.run(main, Args, description=__doc__)
