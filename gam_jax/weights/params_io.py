"""gam_jax params files: a flat safetensors file or an orbax directory, config beside.

* ``*.safetensors``: one tensor per leaf, keyed by its ``/``-joined path
  (``backbone/blocks_0/attn/qkv/kernel``); the config JSON sits in the header metadata.
* any other path: an orbax ``StandardCheckpointer`` directory, with ``config.json``
  written next to the arrays.

Both writes are atomic: a crash leaves either the old file or the new one.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from gam_jax.weights import placement, safetensors_io

FORMAT = "gam_jax.params/1"
CONFIG_FILE = "config.json"


def flatten(params: Mapping) -> dict[str, Any]:
    """``{"a/b/c": leaf}`` for a nested dict of arrays."""
    out = {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(params):
        out["/".join(str(p.key) for p in path)] = leaf
    return out


def unflatten(flat: Mapping[str, Any]) -> dict:
    out: dict = {}
    for key, value in flat.items():
        node = out
        *parents, last = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    return out


def save_params(params: Mapping, path: str | Path, *, config: dict | None = None) -> Path:
    """Writes ``params`` (and the config dict, if given) to ``path``; returns the path."""
    path = Path(path)
    if path.suffix == ".safetensors":
        flat = {k: np.asarray(v) for k, v in flatten(params).items()}
        meta = {"format": FORMAT}
        if config is not None:
            meta["config"] = json.dumps(config, sort_keys=True)
        safetensors_io.save(flat, path, metadata=meta)
        return path
    import orbax.checkpoint as ocp

    path = path.absolute()
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(path, params, force=True)
    ckpt.wait_until_finished()
    if config is not None:
        tmp = path / (CONFIG_FILE + ".tmp")
        tmp.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
        tmp.replace(path / CONFIG_FILE)
    return path


def load_params(
    path: str | Path, *, shardings: placement.Shardings = None
) -> tuple[dict, dict | None]:
    """Reads a file written by :func:`save_params`: (params as jax arrays, config or None).

    Args:
      path: a ``.safetensors`` file or an orbax directory.
      shardings: where each tensor goes (see :mod:`gam_jax.weights.placement`): a pytree
        of ``jax.sharding.Sharding`` like the params, a callable ``key -> Sharding`` on
        the ``/``-joined path, or one Sharding for all. Each tensor is read and placed
        shard by shard, never gathered on one device. None: the default device.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"params file not found: {path}")
    if path.suffix == ".safetensors":
        header, _ = safetensors_io.read_header(path)
        meta = header.get("__metadata__", {})
        if meta.get("format") != FORMAT:
            raise ValueError(
                f"{path}: not a gam_jax params file (metadata format {meta.get('format')!r}); "
                "PyTorch checkpoints are read with gam_jax.weights.da3.load_da3"
            )
        host = safetensors_io.load(path)  # memory-mapped: nothing read yet
        where = str(path)
        target = placement.lookup(shardings, host, where)
        flat = {
            k: placement.put(v, None if target is None else target[k], k, where)
            for k, v in host.items()
        }
        config = json.loads(meta["config"]) if "config" in meta else None
        return unflatten(flat), config
    import orbax.checkpoint as ocp

    ckpt = ocp.StandardCheckpointer()
    target = None
    if shardings is not None:
        # Restore into ShapeDtypeStructs carrying the shardings: orbax reads each
        # device's shard directly.
        tree = ckpt.metadata(path.absolute()).item_metadata
        arrays = flatten(getattr(tree, "tree", tree))
        found = placement.lookup(shardings, arrays, str(path))
        target = unflatten(
            {k: placement.abstract(m, found[k], k, str(path)) for k, m in arrays.items()}
        )
    params = ckpt.restore(path.absolute(), target)
    cfg_file = path / CONFIG_FILE
    config = json.loads(cfg_file.read_text()) if cfg_file.exists() else None
    return params, config


def is_params_file(path: str | Path) -> bool:
    """True for files written by :func:`save_params` (either format)."""
    path = Path(path)
    if path.is_dir():
        return (path / CONFIG_FILE).exists() and (path / "_CHECKPOINT_METADATA").exists()
    if path.suffix != ".safetensors" or not path.is_file():
        return False
    header, _ = safetensors_io.read_header(path)
    return header.get("__metadata__", {}).get("format") == FORMAT
