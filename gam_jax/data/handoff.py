"""Host batches -> global device arrays.

Each process loads its own part of the global batch (``DataConfig.batch_size`` =
global batch / process count); :func:`to_global` stitches the per-process numpy
batches into global ``jax.Array`` s with ``jax.make_array_from_process_local_data``.
Text (``language``) stays on the host: the trainer maps it to T5 embeddings first.
Arrays already on a device (the device backend's frames, one process) are moved into
the sharding as they are.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

HOST_ONLY = frozenset({"language"})


def to_global(batch: Mapping[str, Any], sharding, *, host_only=HOST_ONLY) -> dict[str, Any]:
    """``{key: (B_local, ...) numpy}`` -> ``{key: (B_global, ...) jax.Array}``.

    Args:
      batch: one loader batch of this process (``gam_jax/batch.py`` layout, batched).
      sharding: a ``jax.sharding.Sharding`` whose first axis spans the data-parallel
        devices of all processes, e.g. ``NamedSharding(mesh, P("data"))``.
      host_only: keys passed through unchanged (numpy, this process's rows).
    """
    import jax

    out = {}
    for key, value in batch.items():
        if key in host_only:
            out[key] = value
        elif isinstance(value, jax.Array):
            out[key] = jax.device_put(value, sharding)
        else:
            out[key] = jax.make_array_from_process_local_data(sharding, value)
    return out
