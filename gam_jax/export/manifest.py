"""The export directory: atomic staging, the manifest, and checks of params and files.

Every export directory holds ``manifest.json``::

    {"format": "gam_jax.export/1", "export_format": "torch" | "da3" | "gam-reference",
     "source", "source_kind", "step", "config" (GAMConfig dict), "param_count",
     "tensor_count", "dtype", "gam_jax_version", "created", "missing_groups",
     "files": {relative path: {"sha256", "bytes"}}}

and is written into a temporary sibling directory that replaces ``out`` only when
complete, so a crash leaves either nothing or the previous export.
"""

from __future__ import annotations

import datetime
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gam_jax.utils import files

FORMAT = "gam_jax.export/1"
MANIFEST = "manifest.json"
STATS_FILE = "normalization.json"
EXPORT_FORMATS = ("da3", "gam-reference", "torch")
DTYPES = ("float32", "bfloat16")


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def check_out(out: Path, source: Path) -> None:
    """Refuses an ``out`` that is the checkpoint ``source``, holds it, or lies inside it
    (the rename would replace the checkpoint, or the export would land in what it reads)."""
    src, dst = Path(source).resolve(), Path(out).resolve()
    if src == dst or dst in src.parents:
        raise ValueError(f"--out {out} would replace the checkpoint {source} it exports")
    if src in dst.parents:
        raise ValueError(
            f"--out {out} is inside the checkpoint {source} it exports; write the export outside it"
        )


def staged(out: Path, *, overwrite: bool, protect: Path | None = None):
    """A temporary directory that becomes ``out`` when the block finishes without error
    (:func:`gam_jax.utils.files.atomic_directory`).

    Raises FileExistsError if ``out`` exists and not ``overwrite``; ValueError from
    :func:`check_out` when ``protect`` (the source) is given.
    """
    if protect is not None:
        check_out(out, protect)
    return files.atomic_directory(Path(out), overwrite=overwrite)


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    files.write_text_atomic(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def read_json(path: Path, fmt: str | None = None) -> dict[str, Any]:
    """A JSON file; with ``fmt`` its ``"format"`` entry must equal it (errors name the file)."""
    return files.read_json(path, fmt)


def write_manifest(directory: Path, **fields) -> dict[str, Any]:
    """Writes ``manifest.json`` with the sha256 and size of every other file."""
    from gam_jax import __version__

    files = {}
    for p in sorted(directory.rglob("*")):
        if p.is_file() and p.name != MANIFEST:
            files[p.relative_to(directory).as_posix()] = {
                "sha256": sha256(p),
                "bytes": p.stat().st_size,
            }
    manifest = {
        "format": FORMAT,
        "gam_jax_version": __version__,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        **fields,
        "files": files,
    }
    write_json(directory / MANIFEST, manifest)
    return manifest


def read_manifest(directory: str | Path, *, verify: bool = True) -> dict[str, Any]:
    """``manifest.json`` of an export; with ``verify`` every listed file's sha256 is
    checked (an error names the file that changed or is missing)."""
    directory = Path(directory)
    path = directory / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(
            f"{directory}: no {MANIFEST}; not a directory written by launch/export.py"
        )
    manifest = read_json(path, FORMAT)
    if manifest.get("export_format") not in EXPORT_FORMATS:
        raise ValueError(f"{path}: unknown export_format {manifest.get('export_format')!r}")
    if verify:
        for name, info in manifest.get("files", {}).items():
            f = directory / name
            if not f.is_file():
                raise FileNotFoundError(f"{directory}: {name} is listed in {MANIFEST} but missing")
            if sha256(f) != info["sha256"]:
                raise ValueError(
                    f"{f}: sha256 differs from {MANIFEST}; the file was modified or is corrupt"
                )
    return manifest


def check_params(params: Mapping, shapes: Mapping, where: str) -> None:
    """Every leaf of ``shapes`` (ShapeDtypeStruct tree) present in ``params`` with its
    shape, and nothing else; one error lists the ``/``-joined keys at fault."""
    from gam_jax.weights.params_io import flatten

    have = {k: tuple(np.shape(v)) for k, v in flatten(params).items()}
    want = {k: tuple(v.shape) for k, v in flatten(shapes).items()}
    missing = sorted(set(want) - set(have))
    unexpected = sorted(set(have) - set(want))
    bad = [
        f"{k}: {have[k]}, want {want[k]}" for k in sorted(want) if k in have and have[k] != want[k]
    ]
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} key(s): {missing[:10]}")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)} key(s): {unexpected[:10]}")
    if bad:
        problems.append(f"mis-shaped {len(bad)} key(s): {bad[:10]}")
    if problems:
        raise ValueError(f"{where}: params do not match the config: " + "; ".join(problems))


def cast(a: np.ndarray, dtype: str) -> np.ndarray:
    """A float tensor as float32 or bfloat16 (other dtypes unchanged)."""
    import ml_dtypes

    a = np.asarray(a)
    if not np.issubdtype(a.dtype, np.floating) and a.dtype != ml_dtypes.bfloat16:
        return a
    target = np.dtype(ml_dtypes.bfloat16) if dtype == "bfloat16" else np.dtype(np.float32)
    if a.dtype == target:
        return a
    return a.astype(np.float32).astype(target)
