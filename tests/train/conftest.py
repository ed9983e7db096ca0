"""Trainer tests: a subprocess runner with 8 fake CPU devices, and a shared T5 directory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT = 900


def worker_env(devices: int = 8, **extra) -> dict:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}"
    ).strip()
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def run_worker(scenario: str, workdir: Path, opts: dict | None = None, devices: int = 8) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "tests.train._worker",
        scenario,
        str(workdir),
        json.dumps(opts or {}),
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=TIMEOUT, cwd=ROOT, env=worker_env(devices)
    )
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT ") :])
    tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-40:])
    raise RuntimeError(f"trainer worker {scenario} failed (exit {proc.returncode}):\n{tail}")


@pytest.fixture(scope="session")
def t5_dir(tmp_path_factory):
    """A random small T5 in HF layout, shared by every trainer test (``--t5 DIR``)."""
    from gam_jax.train import language
    from tests.train import tiny

    work = tmp_path_factory.mktemp("t5_home")
    return language.build(language.RANDOM, tiny.model(), work).source
