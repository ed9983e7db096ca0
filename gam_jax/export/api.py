"""Export a GAM checkpoint to a PyTorch format, and import an export back.

    from gam_jax.export import export, load_export

    manifest = export("runs/gam/policy_20000", "torch", "exports/gam_torch")
    back = load_export("exports/gam_torch")          # Checkpoint: config, params, stats

Formats (:data:`FORMATS`): ``da3`` (:mod:`.da3_hub`), ``gam-reference``
(:mod:`.reference`), ``torch`` (:mod:`.torch_format`). Every export writes
``normalization.json`` and ``manifest.json`` (:mod:`.manifest`); bfloat16 is asked for
explicitly (``dtype="bfloat16"``), never a default.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

from gam_jax.export import da3_hub, manifest, reference, torch_format
from gam_jax.export.source import Checkpoint, read_checkpoint

FORMATS = manifest.EXPORT_FORMATS
_WRITERS = {"da3": da3_hub.write, "gam-reference": reference.write, "torch": torch_format.write}


def unscanned(config):
    """``config`` with ``backbone.scan`` off: the per-block layout (``backbone/blocks_{i}``)
    that checkpoints and every export hold, whatever the training ran."""
    return config.replace(backbone=config.backbone.replace(scan=False))


@functools.lru_cache(maxsize=8)
def param_shapes(config) -> dict:
    """``GAM(config).param_shapes()`` in the per-block layout; cached."""
    from gam_jax.models.gam import GAM

    return GAM(unscanned(config)).param_shapes()


def per_block(ckpt: Checkpoint) -> Checkpoint:
    """``ckpt`` with DA3 params in the stacked scan layout converted to per-block names."""
    from gam_jax.models.da3 import scan

    da3 = ckpt.params["da3"]
    if not scan.is_stacked(da3["backbone"]):
        return ckpt
    params = {**ckpt.params, "da3": scan.unstack_blocks(da3, ckpt.config.backbone)}
    return dataclasses.replace(ckpt, params=params)


def _stats_dict(ckpt: Checkpoint) -> dict[str, Any]:
    return {
        "action": ckpt.action_stats.to_dict(),
        "proprio": None if ckpt.proprio_stats is None else ckpt.proprio_stats.to_dict(),
        "stats_key": ckpt.stats_key,
    }


def export(
    checkpoint: str | Path | Checkpoint,
    fmt: str,
    out: str | Path,
    *,
    dtype: str = "float32",
    overwrite: bool = False,
    **read_kwargs,
) -> dict[str, Any]:
    """Writes ``checkpoint`` in format ``fmt`` to the directory ``out``.

    Args:
      checkpoint: a policy directory, a trainer run directory, a reference ``.pt``, or a
        :class:`~gam_jax.export.source.Checkpoint`.
      fmt: one of :data:`FORMATS`.
      out: the export directory; refused if it exists unless ``overwrite``.
      dtype: ``"float32"`` (default; imports back bit-exactly) or ``"bfloat16"``.
      read_kwargs: for :func:`~gam_jax.export.source.read_checkpoint` (``use_ema``,
        ``stats_key``, ``allow_pickle``, ``da3_extras``).

    Returns:
      The manifest written.
    """
    from gam_jax.utils.config import to_dict

    if fmt not in FORMATS:
        raise ValueError(f"export format must be one of {FORMATS}, got {fmt!r}")
    if dtype not in manifest.DTYPES:
        raise ValueError(f"export dtype must be one of {manifest.DTYPES}, got {dtype!r}")
    out = Path(out)
    if not isinstance(checkpoint, Checkpoint):
        manifest.check_out(out, Path(checkpoint))  # before "exists": never suggest overwriting it
    if out.exists() and not overwrite:  # before the (slow) read
        raise FileExistsError(f"{out} exists; pass --overwrite (overwrite=True) to replace it")
    ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else read_checkpoint(
        checkpoint, **read_kwargs
    )  # fmt: skip
    ckpt = per_block(ckpt)
    manifest.check_params(ckpt.params, param_shapes(ckpt.config), ckpt.source)
    protect = Path(ckpt.source) if ckpt.source else None
    with manifest.staged(out, overwrite=overwrite, protect=protect) as tmp:
        info = _WRITERS[fmt](ckpt, tmp, dtype)
        manifest.write_json(tmp / manifest.STATS_FILE, _stats_dict(ckpt))
        written = manifest.write_manifest(
            tmp,
            export_format=fmt,
            source=str(Path(ckpt.source).resolve()) if ckpt.source else None,
            source_kind=ckpt.kind,
            step=ckpt.step,
            config=to_dict(ckpt.config),
            dtype=dtype,
            missing_groups=info.pop("missing_groups", []),
            **info,
        )
    return written


def load_export(directory: str | Path, *, verify: bool = True) -> Checkpoint:
    """Reads an export back into gam_jax.

    ``da3`` exports give ``params = {"da3": ...}`` only (with the GAM config and stats
    they came from); ``gam-reference`` and ``torch`` give the whole GAM. The config is the
    manifest's (the one exported); params are in the per-block layout (for
    ``DA3Config.scan``, stack them with ``gam_jax.models.da3.scan.stack_blocks``). Files are
    checked against the manifest's sha256 unless ``verify=False``.
    """
    from gam_jax.models.gam import GAMConfig
    from gam_jax.policy import NormStats
    from gam_jax.utils.config import from_dict

    directory = Path(directory)
    m = manifest.read_manifest(directory, verify=verify)
    fmt = m["export_format"]
    config = from_dict(GAMConfig, m["config"], _where=f"{directory / manifest.MANIFEST}: config")
    stats = manifest.read_json(directory / manifest.STATS_FILE)
    flat = unscanned(config)  # the readers build per-block params
    if fmt == "gam-reference":
        ref = reference.read(directory, flat)
        params, action, proprio = ref.params, ref.action_stats, ref.proprio_stats
        if stats["proprio"] is None:  # the file stores no proprio normaliser then
            proprio = None
    else:
        reader = da3_hub.read if fmt == "da3" else torch_format.read
        params = reader(directory, flat)
        action = NormStats.from_dict(stats["action"])
        proprio = None if stats["proprio"] is None else NormStats.from_dict(stats["proprio"])
    return Checkpoint(
        config=config,
        params=params,
        action_stats=action,
        proprio_stats=proprio,
        source=str(directory),
        kind=f"export:{fmt}",
        step=m.get("step"),
        stats_key=stats.get("stats_key"),
    )
