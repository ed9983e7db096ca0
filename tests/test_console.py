"""gam_jax.utils.console: the libraries quiet by default and all of them back with
``--verbose``; gam_jax's own log lines on the console either way; children follow."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gam_jax.utils import console

ROOT = Path(__file__).resolve().parents[1]

# Each library's noise as it arises in a run (triggered directly where the real trigger
# needs a long run: orbax's slow-save warning, a TensorFlow deprecation).
_SCRIPT = textwrap.dedent(
    """
    import logging, os, subprocess, sys, warnings
    from gam_jax.utils import console

    console.setup(console.flag(sys.argv[1:]))
    print("TF_CPP_MIN_LOG_LEVEL", os.environ.get("TF_CPP_MIN_LOG_LEVEL"), flush=True)
    logging.getLogger("gam_jax.train.trainer").info("resumed from somewhere")
    from absl import logging as absl_logging  # orbax logs through absl

    absl_logging.warning("Waiting for previous save to complete took 9 seconds.")
    from gam_jax.data import tf_setup

    tf_setup.tf().get_logger().warning("From x: calling y (from tensorflow.z) is deprecated")
    warnings.warn_explicit("old api", FutureWarning, "x.py", 1, module="tensorflow.python.x")
    console.init_warp()
    import mujoco
    from mujoco import mjx

    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>'
    )
    mx = console.sim_overflow_warnings(mjx.put_model(m, impl="warp"))
    print("warn_overflow", mx.opt._impl.warn_overflow, flush=True)
    child = [sys.executable, "-c", "import os; print('child', os.environ['GAM_VERBOSE'])"]
    subprocess.run(child, check=True)
    """
)


def _run(tmp_path, *args):
    script = tmp_path / "noisy.py"
    script.write_text(_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k not in ("GAM_VERBOSE", "TF_CPP_MIN_LOG_LEVEL")}
    env.update(JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, str(script), *args],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc.stdout, proc.stderr


def test_quiet_by_default_and_everything_back_with_verbose(tmp_path):
    pytest.importorskip("warp")
    out, err = _run(tmp_path)
    assert "TF_CPP_MIN_LOG_LEVEL 3" in out
    assert "resumed from somewhere" in err.splitlines()  # gam_jax's own line, as it is
    noises = ("Waiting for previous save", "deprecated", "old api", "Warp", "CUDA driver")
    for noise in (*noises, "absl::InitializeLog"):
        assert noise not in out + err, (noise, err[-2000:])
    assert "warn_overflow 0" in out and "child 0" in out

    out, err = _run(tmp_path, "--verbose")
    assert "TF_CPP_MIN_LOG_LEVEL None" in out
    assert "resumed from somewhere" in err.splitlines()
    for shown in ("Waiting for previous save", "is deprecated", "old api", "Warp"):
        assert shown in out + err, (shown, err[-2000:])
    if not Path("/proc/driver/nvidia").exists():  # Warp's warning on a machine without GPU
        assert "CUDA driver" in out + err
    assert "absl::InitializeLog" in err  # TensorFlow's C++ start-up
    assert "warn_overflow 0" not in out and "child 1" in out


def test_flag_reads_the_last_verbose_flag():
    assert console.flag([]) is None
    assert console.flag(["--steps", "3", "--verbose"]) is True
    assert console.flag(["--verbose", "--no-verbose"]) is False
    assert console.flag(["--verbose=False"]) is False


def test_pretrain_has_a_verbose_flag():
    sys.path.insert(0, str(ROOT / "launch"))
    try:
        import pretrain
    finally:
        sys.path.pop(0)
    cfg, _ = pretrain.parse(["--verbose"])
    assert cfg.verbose is True and pretrain.parse([])[0].verbose is False
