"""Shared test setup. Tests run on the CPU by default; GPU tests are marked `gpu`."""

import os

# Tests must not grab a GPU's whole memory when one exists (device machine runs).
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

# XLA's CPU backend at LLVM -O0: the suite is dominated by compiling small programs (the
# tiny trainer step compiles in ~27 s instead of ~66 s) and runs little compute, so the
# slower generated code costs less than it saves. Subprocesses the tests start inherit it.
# GAM_TEST_XLA_OPT=1 keeps XLA's default optimisation.
if os.environ.get("GAM_TEST_XLA_OPT") != "1":
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    ).strip()

# MuJoCo picks its GL backend at first import; the depth re-rendering tests need EGL
# (software EGL works on CPU-only machines) whichever test module imports mujoco first.
os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_configure(config):
    # One XLA compilation cache per test session, shared with the subprocesses tests
    # start: the trainer tests compile the same step in several runs and processes.
    import tempfile

    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="gam_jax_xla_"))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")


def pytest_collection_modifyitems(config, items):
    # Under pytest-xdist (the default addopts run two workers, --dist loadgroup) a test
    # directory is one group: the session fixtures of its conftest (the MJX worker run of
    # tests/sim, the datasets of tests/data) are then built once, not once per worker.
    import pytest

    root = config.rootpath / "tests"
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            rel = item.path.parent.relative_to(root).as_posix()
            item.add_marker(pytest.mark.xdist_group(rel if rel != "." else "tests"))
