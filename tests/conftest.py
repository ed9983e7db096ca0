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


# Directories whose conftest builds expensive session fixtures: one xdist group each, so
# they are built once (the MJX worker run of tests/sim, the datasets of tests/data).
SHARED_DIRS = ("sim", "data", "export", "models/da3")


def pytest_collection_modifyitems(config, items):
    # Under pytest-xdist (addopts: two workers, --dist loadgroup): a SHARED_DIRS directory
    # is one group, any other module one group (its module fixtures built once), except
    # tests/train, whose tests each compile their own trainer step and are spread singly.
    import pytest

    root = config.rootpath / "tests"
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        rel = item.path.parent.relative_to(root).as_posix()
        if rel == "train":
            continue
        shared = next((d for d in SHARED_DIRS if rel == d or rel.startswith(d + "/")), None)
        item.add_marker(pytest.mark.xdist_group(shared or item.path.relative_to(root).as_posix()))
