"""The device mesh and sharding rules over parameter paths.

A mesh has two axes, ``data`` and ``fsdp``. Parameters (and the optimizer state, whose
paths end in the parameter's path) are sharded by rules: regular expressions over the
``/``-joined path, first match wins, each mapping to a spec:

* ``fsdp``: shard the largest dimension divisible by the fsdp axis size, if the array is
  at least ``min_shard_mb``; replicate otherwise (the default rule for every path);
* ``replicate``;
* an explicit per-dimension list, e.g. ``None,fsdp``.

Batches are sharded over both axes on their first dimension: every device holds
``global batch / devices`` samples; FSDP all-gathers parameters per use and
reduce-scatters their gradients.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from gam_jax.train.config import MeshConfig

AXES = ("data", "fsdp")
BATCH_AXES = ("data", "fsdp")  # the batch dimension spans every device


def mesh_shape(cfg: MeshConfig, num_devices: int) -> tuple[int, int]:
    """(data, fsdp) sizes for ``num_devices``; -1 fills. Errors name the config field."""
    data, fsdp = cfg.data, cfg.fsdp
    if data == -1:
        if num_devices % fsdp:
            raise ValueError(f"MeshConfig.fsdp={fsdp} does not divide the {num_devices} devices")
        data = num_devices // fsdp
    elif fsdp == -1:
        if num_devices % data:
            raise ValueError(f"MeshConfig.data={data} does not divide the {num_devices} devices")
        fsdp = num_devices // data
    if data * fsdp != num_devices:
        raise ValueError(
            f"MeshConfig data={data} x fsdp={fsdp} = {data * fsdp} devices, but there are "
            f"{num_devices}; use -1 for one axis to fill"
        )
    return data, fsdp


def make_mesh(cfg: MeshConfig, devices: Sequence | None = None) -> Mesh:
    """A ``Mesh`` with axes (data, fsdp) over ``devices`` (default: all, every process)."""
    devices = list(jax.devices() if devices is None else devices)
    shape = mesh_shape(cfg, len(devices))
    try:
        from jax.experimental import mesh_utils

        # Topology-aware order on GPUs/TPUs (fsdp groups inside a host / slice first).
        arr = mesh_utils.create_device_mesh(shape, devices=devices)
    except Exception:  # CPU devices, or a device count the helper cannot lay out
        arr = np.asarray(devices).reshape(shape)
    return Mesh(arr, AXES)


def path_str(path) -> str:
    """``/``-joined key path of a pytree leaf (dict keys, sequence indices, attributes)."""
    parts = []
    for k in path:
        for attr in ("key", "name", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return "/".join(parts)


def parse_rules(rules: Sequence[str]) -> list[tuple[re.Pattern, str]]:
    """``["REGEX=SPEC", ...]`` -> compiled rules, then the default ``.*=fsdp``."""
    out = []
    for i, r in enumerate(rules):
        pattern, _, spec = r.rpartition("=")
        try:
            out.append((re.compile(pattern), spec.strip()))
        except re.error as e:
            raise ValueError(f"MeshConfig.rules[{i}]: bad regex {pattern!r} ({e})") from None
    out.append((re.compile(".*"), "fsdp"))
    return out


def spec_for(
    path: str, shape: tuple[int, ...], itemsize: int, rules, fsdp_size: int, min_mb: float
) -> PartitionSpec:
    """The PartitionSpec of one array from the first rule whose regex matches ``path``."""
    for pattern, spec in rules:
        if not pattern.search(path):
            continue
        if spec == "replicate":
            return PartitionSpec()
        if spec == "fsdp":
            return _fsdp_spec(shape, itemsize, fsdp_size, min_mb)
        dims = [None if d.strip() in ("None", "") else d.strip() for d in spec.split(",")]
        if len(dims) != len(shape):
            raise ValueError(
                f"sharding rule {pattern.pattern!r}={spec!r} has {len(dims)} dims but "
                f"{path} has shape {shape}"
            )
        return PartitionSpec(*dims)
    return PartitionSpec()


def _fsdp_spec(shape, itemsize, fsdp_size, min_mb) -> PartitionSpec:
    if fsdp_size == 1 or not shape or math.prod(shape) * itemsize < min_mb * 2**20:
        return PartitionSpec()
    order = sorted(range(len(shape)), key=lambda i: -shape[i])
    for i in order:
        if shape[i] % fsdp_size == 0:
            dims = [None] * len(shape)
            dims[i] = "fsdp"
            return PartitionSpec(*dims)
    return PartitionSpec()


def tree_shardings(tree, mesh: Mesh, cfg: MeshConfig):
    """NamedShardings for every leaf of ``tree`` (arrays or ShapeDtypeStructs)."""
    rules = parse_rules(cfg.rules)
    fsdp = mesh.shape["fsdp"]

    def one(path, leaf):
        shape = tuple(getattr(leaf, "shape", ()))
        itemsize = np.dtype(getattr(leaf, "dtype", np.float32)).itemsize
        spec = spec_for(path_str(path), shape, itemsize, rules, fsdp, cfg.min_shard_mb)
        return NamedSharding(mesh, spec)

    return jax.tree_util.tree_map_with_path(one, tree)


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) dimension over every device."""
    return NamedSharding(mesh, PartitionSpec(BATCH_AXES))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def check_batch_divisible(global_batch: int, mesh: Mesh) -> None:
    n = mesh.shape["data"] * mesh.shape["fsdp"]
    if global_batch % n:
        raise ValueError(
            f"TrainConfig.batch_size={global_batch} must be a multiple of the {n} devices of "
            f"the mesh (data {mesh.shape['data']} x fsdp {mesh.shape['fsdp']})"
        )


def bytes_per_device(tree, shardings) -> int:
    """Bytes each device holds of ``tree`` under ``shardings`` (the largest shard)."""
    total = 0
    for leaf, s in zip(
        jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(shardings), strict=True
    ):
        shard = s.shard_shape(tuple(leaf.shape))
        total += math.prod(shard) * np.dtype(leaf.dtype).itemsize
    return total
