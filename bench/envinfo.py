"""What every benchmark record carries: card, driver, clocks, versions, flags, date.

Nothing here imports a framework at module load: :func:`software` reads the versions of
the frameworks named (importing them then), so a PyTorch-only script never starts JAX.

Example::

    from bench import envinfo
    rec = {"name": "matmul", **envinfo.environment(("jax", "torch"))}
    rec["clocks_before"] = envinfo.clocks_text()
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
from pathlib import Path

GPU_FIELDS = (
    "name",
    "driver_version",
    "memory.total",
    "clocks.sm",
    "clocks.max.sm",
    "clocks.mem",
    "power.draw",
    "power.limit",
    "temperature.gpu",
    "clocks_event_reasons.active",
)


def nvidia_smi(*args: str, timeout: float = 20.0) -> str | None:
    """stdout of ``nvidia-smi args``, or None where there is no nvidia-smi / GPU."""
    try:
        out = subprocess.run(
            ["nvidia-smi", *args], capture_output=True, text=True, timeout=timeout, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout


def gpu_query(fields: tuple[str, ...] = GPU_FIELDS) -> list[dict[str, str]]:
    """One dict per GPU with the ``--query-gpu`` fields; [] without a GPU.

    Fields this driver does not know are dropped one by one (older drivers call
    ``clocks_event_reasons`` ``clocks_throttle_reasons``).
    """
    fields = list(fields)
    while fields:
        out = nvidia_smi(f"--query-gpu={','.join(fields)}", "--format=csv,noheader,nounits")
        if out is not None:
            rows = [r.split(", ") for r in out.strip().splitlines() if r.strip()]
            return [dict(zip(fields, r, strict=False)) for r in rows]
        if nvidia_smi("-L") is None:
            return []
        fields.pop()  # the last field is the likeliest unknown one
    return []


def device_name() -> str:
    """The name nvidia-smi prints for GPU 0, else ``CPU (<cores> cores)``."""
    gpus = gpu_query(("name",))
    if gpus:
        return gpus[0]["name"]
    return f"CPU ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"


def clocks_text() -> str | None:
    """``nvidia-smi -q -d CLOCK`` (application, current and max clocks), or None."""
    return nvidia_smi("-q", "-d", "CLOCK")


def _jax_versions() -> dict:
    import jax
    import jaxlib

    info = {"jax": jax.__version__, "jaxlib": jaxlib.__version__}
    try:
        from jax._src.lib import cuda_versions

        if cuda_versions is not None:
            info["cudnn_jax"] = cuda_versions.cudnn_get_version()
            info["cuda_runtime_jax"] = cuda_versions.cuda_runtime_get_version()
    except Exception as e:  # private API: record why instead of failing the benchmark
        info["cudnn_jax"] = f"unknown ({type(e).__name__}: {e})"
    devs = jax.devices()
    info["jax_backend"] = jax.default_backend()
    info["jax_device_kind"] = devs[0].device_kind
    info["jax_device_count"] = len(devs)
    return info


def _torch_versions() -> dict:
    import torch

    info = {"torch": torch.__version__, "torch_cuda": torch.version.cuda}
    if torch.backends.cudnn.is_available():
        info["cudnn_torch"] = torch.backends.cudnn.version()
    if torch.cuda.is_available():
        info["torch_device"] = torch.cuda.get_device_name(0)
    return info


def software(frameworks: tuple[str, ...] = ()) -> dict:
    """Python, the named frameworks' versions (``"jax"``, ``"torch"``) and GPU env vars."""
    info = {"python": platform.python_version()}
    for fw in frameworks:
        try:
            info.update({"jax": _jax_versions, "torch": _torch_versions}[fw]())
        except ImportError as e:
            info[fw] = f"not importable: {e}"
    for var in (
        "XLA_FLAGS",
        "XLA_PYTHON_CLIENT_PREALLOCATE",
        "XLA_PYTHON_CLIENT_MEM_FRACTION",
        "XLA_PYTHON_CLIENT_ALLOCATOR",
        "CUDA_VISIBLE_DEVICES",
        "TORCHINDUCTOR_CACHE_DIR",
    ):
        info[var] = os.environ.get(var)
    return info


def environment(frameworks: tuple[str, ...] = ()) -> dict:
    """The machine part of a record: date, device, driver, GPU state, versions, load."""
    gpus = gpu_query()
    gpu = gpus[0] if gpus else {}
    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "device": gpu.get("name") or device_name(),
        "driver": gpu.get("driver_version"),
        "gpu_state": gpu,
        "host": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "kernel": platform.release(),
            "loadavg": [round(x, 2) for x in os.getloadavg()],
        },
        "software": software(frameworks),
    }


def write_record(path: str | None, record: dict) -> None:
    """Writes ``record`` as indented JSON to ``path`` (parents made); None = nowhere."""
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(record, indent=1, default=str))


def sim_versions() -> dict:
    """MuJoCo, Warp, JAX and the device of a simulator benchmark's record (after the
    environment is built: :func:`gam_jax.sim.evaluator.environment_info` asks Warp)."""
    from gam_jax.sim import evaluator

    info = evaluator.environment_info()
    return {k: info[k] for k in ("mujoco", "warp", "jax", "device")}
