"""The first command's demonstration stage prints no library start-up noise by default
(TensorFlow's oneDNN notice and absl's pre-init line came from the RLDS writer importing
TensorFlow itself, around gam_jax.data.tf_setup)."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOISE = ("oneDNN custom operations", "absl::InitializeLog", "Could not find the CUDA driver")


def _make_demos(tmp_path, *extra, env=None):
    cmd = [sys.executable, str(ROOT / "launch" / "make_demos.py"), "--out", str(tmp_path / "d"),
           "--episodes", "1", "--num-envs", "2", "--image-size", "28", "--suite", "lift_can", *extra]  # fmt: skip
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=600, env={**os.environ, **(env or {})}
    )


def test_make_demos_is_quiet_by_default(tmp_path):
    proc = _make_demos(tmp_path, env={"GAM_VERBOSE": "0"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout + proc.stderr
    assert "wrote 1 episodes" in out
    assert not [n for n in NOISE if n in out], out[-3000:]
