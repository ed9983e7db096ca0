"""Multi-process start-up: ``jax.distributed.initialize`` from the environment.

* SLURM (``SLURM_NTASKS`` > 1) and Cloud TPU pods: jax detects the coordinator itself.
* Anywhere else: ``GAM_COORDINATOR`` (host:port of process 0), ``GAM_NUM_PROCESSES``,
  ``GAM_PROCESS_ID`` and optionally ``GAM_LOCAL_DEVICE_IDS`` (comma list).
* One process (none of the above): nothing to do.

On CPU-only hosts the cross-process collectives go through gloo.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)
_DONE = False


def _on_tpu_pod() -> bool:
    return bool(os.environ.get("TPU_WORKER_HOSTNAMES") or os.environ.get("CLOUD_TPU_TASK_ID"))


def initialize() -> bool:
    """Starts the multi-process runtime if the environment asks for one; True if it did."""
    global _DONE
    if _DONE:
        return True
    import jax

    coordinator = os.environ.get("GAM_COORDINATOR")
    slurm = int(os.environ.get("SLURM_NTASKS", "1")) > 1
    if not (coordinator or slurm or _on_tpu_pod()):
        return False
    kwargs = {}
    if coordinator:
        try:
            kwargs = dict(
                coordinator_address=coordinator,
                num_processes=int(os.environ["GAM_NUM_PROCESSES"]),
                process_id=int(os.environ["GAM_PROCESS_ID"]),
            )
        except KeyError as e:
            raise ValueError(
                f"GAM_COORDINATOR is set but {e.args[0]} is not: set GAM_NUM_PROCESSES and "
                "GAM_PROCESS_ID too"
            ) from None
        if ids := os.environ.get("GAM_LOCAL_DEVICE_IDS"):
            kwargs["local_device_ids"] = [int(i) for i in ids.split(",")]
    if os.environ.get("JAX_PLATFORMS", "").startswith("cpu") or not _has_accelerator():
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(**kwargs)
    _DONE = True
    log.info(
        "process %d of %d, %d local / %d global devices",
        jax.process_index(),
        jax.process_count(),
        jax.local_device_count(),
        jax.device_count(),
    )
    return True


def _has_accelerator() -> bool:
    import importlib.util

    return any(
        importlib.util.find_spec(m) is not None
        for m in ("jax_cuda12_plugin", "jax_cuda13_plugin", "libtpu")
    )
