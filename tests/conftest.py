"""Shared test setup. Tests run on the CPU by default; GPU tests are marked `gpu`."""

import os

# Tests must not grab a GPU's whole memory when one exists (device machine runs).
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

# MuJoCo picks its GL backend at first import; the depth re-rendering tests need EGL
# (software EGL works on CPU-only machines) whichever test module imports mujoco first.
os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_configure(config):
    # One XLA compilation cache per test session, shared with the subprocesses tests
    # start: the trainer tests compile the same step in several runs and processes.
    import tempfile

    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="gam_jax_xla_"))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
