"""SIGTERM to the process group of a run on the grain backend with worker processes (what
the device script's ``timeout -s TERM`` sends) ends in a saved checkpoint and policy
directory of the step reached; a loader, or a side job of the step (the depth image), that
fails after the signal still saves."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gam_jax.data.fixtures.images import scene
from gam_jax.data.sim_records import SimRecordWriter
from gam_jax.train import data as data_lib
from gam_jax.train import train
from tests.train import tiny
from tests.train.conftest import ROOT, worker_env

S = 28


def _steps(T: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {
        "image_external": np.stack([scene(S, S, seed, t) for t in range(T)]),
        "image_wrist": np.stack([scene(S, S, seed + 50, t) for t in range(T)]),
        "proprio": rng.normal(size=(T, 7)).astype(np.float32),
        "action": rng.normal(size=(T, 7)).astype(np.float32),
        "depth_external": rng.uniform(0.3, 2.0, (T, S, S)).astype(np.float32),
        "depth_wrist": rng.uniform(0.1, 0.9, (T, S, S)).astype(np.float32),
    }


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """gam_sim episode records (4 episodes, 28 px, depth), written without TensorFlow."""
    root = tmp_path_factory.mktemp("grain_records")
    with SimRecordWriter(root, "gam_sim", image_size=S, episodes_per_shard=2) as w:
        for k, T in enumerate((14, 12, 16, 13)):
            w.add_episode(f"episode_{k}", _steps(T, k), language="lift the can")
    return root


# Slow (42 s here): the end-to-end run; the default suite keeps its two halves, the workers'
# immunity (tests/data/test_grain_workers.py) and the trainer's fallback (below).
@pytest.mark.slow
def test_sigterm_to_the_group_saves(tmp_path, records, t5_dir):
    data = {
        "mixture": {"datasets": ["gam_sim"], "gam_sim_weight": 1.0},
        "data_dir": str(records),
        "backend": "grain",
        "grain_workers": 2,
        "grain_group": 2,
        "parallel": 1,
        "resume": "reseed",
    }
    opts = {
        "steps": 10_000,
        "t5": t5_dir,
        "source": "rlds",
        "data": data,
        "checkpoint": {"every": 10_000, "async_save": False},
    }
    cmd = [sys.executable, "-m", "tests.train._worker", "train", str(tmp_path), json.dumps(opts)]
    log = tmp_path / "out.txt"
    with open(log, "w") as out:  # a file, not a pipe: nothing blocks on a full pipe
        proc = subprocess.Popen(
            cmd, cwd=ROOT, env=worker_env(1), stdout=out, stderr=subprocess.STDOUT,
            start_new_session=True,  # a process group of its own: the run and its workers
        )  # fmt: skip
    try:
        deadline = time.time() + 300
        # Training has started (the workers are serving batches) once step 1 ran.
        while "compiled (and ran step 1)" not in log.read_text():
            assert proc.poll() is None and time.time() < deadline, log.read_text()[-3000:]
            time.sleep(0.5)
        time.sleep(2)  # a few steps more
        os.killpg(proc.pid, signal.SIGTERM)  # the whole group, as `timeout -s TERM` does
        rc = proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    assert rc == 0, text[-3000:]
    result = json.loads(next(ln for ln in text.splitlines() if ln.startswith("RESULT "))[7:])
    assert result["stopped"] == "SIGTERM" and result["step"] >= 1
    step = result["step"]
    assert (tmp_path / "checkpoints" / str(step)).is_dir()
    assert (tmp_path / f"policy_{step}" / "params.safetensors").is_file()


def _failing_next(fail_at: int, signal_first: bool):
    """SyntheticLoader.__next__ whose ``fail_at``-th call raises as Grain's does when a
    SIGTERM killed its workers (sending the SIGTERM first when ``signal_first``)."""
    real, calls = data_lib.SyntheticLoader.__next__, [0]

    def __next__(self):
        calls[0] += 1
        if calls[0] == fail_at:
            if signal_first:
                os.kill(os.getpid(), signal.SIGTERM)
            raise RuntimeError("Worker process was terminated unexpectedly with exit code -15")
        return real(self)

    return __next__


def test_a_loader_failure_after_sigterm_is_the_stop(tmp_path, t5_dir, monkeypatch):
    monkeypatch.setattr(data_lib.SyntheticLoader, "__next__", _failing_next(3, True))
    out = train(tiny.train_config(tmp_path, steps=10, t5=t5_dir))
    assert out["stopped"] == "SIGTERM" and out["step"] == 2
    assert (tmp_path / "checkpoints" / "2").is_dir()
    assert (tmp_path / "policy_2" / "params.safetensors").is_file()
    # Without a signal the loader's error is the run's.
    monkeypatch.setattr(data_lib.SyntheticLoader, "__next__", _failing_next(2, False))
    with pytest.raises(RuntimeError, match="terminated unexpectedly"):
        train(tiny.train_config(tmp_path / "other", steps=10, t5=t5_dir))


def test_a_side_job_failing_after_sigterm_is_the_stop(tmp_path, t5_dir, monkeypatch):
    """The group's SIGTERM also kills ptxas, so a jit the depth image compiles just then
    fails (the first-hour call of 2026-12-24 lost its run to it); with the signal received
    the trainer saves the step instead, without it the error stays the run's."""
    import dataclasses

    from gam_jax.train import trainer

    def failing_depth(signal_first):
        def _log_depth(*args):
            if signal_first:
                os.kill(os.getpid(), signal.SIGTERM)
            raise RuntimeError("INTERNAL: ptxas exited with non-zero error code 15")

        return _log_depth

    def cfg(path):
        c = tiny.train_config(path, steps=10, t5=t5_dir)
        return dataclasses.replace(c, log=dataclasses.replace(c.log, depth_image_every=3))

    monkeypatch.setattr(trainer, "_log_depth", failing_depth(True))
    out = train(cfg(tmp_path))
    assert out["stopped"] == "SIGTERM" and out["step"] == 3
    assert (tmp_path / "checkpoints" / "3").is_dir()
    assert (tmp_path / "policy_3" / "params.safetensors").is_file()
    monkeypatch.setattr(trainer, "_log_depth", failing_depth(False))
    with pytest.raises(RuntimeError, match="ptxas"):
        train(cfg(tmp_path / "other"))
