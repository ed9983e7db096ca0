"""Checkpoints: exact resume (data iterator included), a corrupt newest checkpoint is
skipped, SIGTERM leaves a restorable checkpoint, restore onto another mesh."""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import time

import pytest

from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.fixtures import sim as sim_fixture
from gam_jax.train import config as C
from gam_jax.train import train
from tests.train import tiny
from tests.train.conftest import ROOT, run_worker, worker_env


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory):
    """A gam_sim-layout RLDS dataset of 4 short episodes (32 px, depth)."""
    root = tmp_path_factory.mktemp("train_data")
    sim_fixture.write(root, "gam_sim", (14, 12, 16, 13), size=32)
    return root


def rlds_config(workdir, data_root, stats_dir, t5, **kw) -> C.TrainConfig:
    data = DataConfig(
        mixture=MixtureConfig(datasets=("gam_sim",), gam_sim_weight=1.0),
        data_dir=str(data_root),
        stats_dir=str(stats_dir),
        shuffle_buffer=16,
        episode_buffer=2,
        interleave=2,
        parallel=1,
        deterministic=True,
        resume="exact",
    )
    return tiny.train_config(workdir, source="rlds", data=data, t5=t5, **kw)


def test_stop_resume_continue_equals_uninterrupted(tmp_path, sim_data, t5_dir):
    stats = tmp_path / "stats"
    full = train(rlds_config(tmp_path / "full", sim_data, stats, t5_dir, steps=4))
    cfg = rlds_config(tmp_path / "split", sim_data, stats, t5_dir, steps=4)
    first = train(cfg, stop_after=2)
    assert first["stopped"] == "stop_after" and first["step"] == 2
    second = train(cfg)
    assert second["start_step"] == 2
    assert first["losses"] + second["losses"] == full["losses"]  # bit-identical


def test_truncated_newest_checkpoint_is_skipped(tmp_path, t5_dir, caplog):
    cfg = tiny.train_config(tmp_path, steps=4, t5=t5_dir)
    train(cfg)
    newest = tmp_path / "checkpoints" / "4" / "state"
    files = sorted((f for f in newest.rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    big = files[-1]
    big.write_bytes(big.read_bytes()[: big.stat().st_size // 3])  # cut short
    with caplog.at_level(logging.WARNING, logger="gam_jax.train.checkpoints"):
        out = train(cfg.replace(steps=5))
    assert out["start_step"] == 2 and out["step"] == 5
    assert any("checkpoints/4" in r.getMessage() for r in caplog.records)
    assert [
        p.name.split(".")[0] for p in (tmp_path / "checkpoints" / "unrestorable").iterdir()
    ] == ["4"]
    assert (tmp_path / "checkpoints" / "4").is_dir()  # written again by the resumed run


def test_sigterm_saves_a_restorable_checkpoint(tmp_path, t5_dir):
    import json

    opts = {"steps": 10_000, "t5": t5_dir, "checkpoint": {"every": 10_000, "async_save": True}}
    cmd = [sys.executable, "-m", "tests.train._worker", "train", str(tmp_path), json.dumps(opts)]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=worker_env(1),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.time() + 600
    while not (tmp_path / "config.json").exists():  # written once SIGTERM is handled
        assert proc.poll() is None and time.time() < deadline, proc.stdout.read()[-3000:]
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=600)
    result = json.loads(next(ln for ln in out.splitlines() if ln.startswith("RESULT "))[7:])
    assert result["stopped"] == "SIGTERM"
    stopped_at = result["step"]
    assert (tmp_path / "checkpoints" / str(stopped_at)).is_dir()
    assert (tmp_path / f"policy_{stopped_at}" / "params.safetensors").is_file()
    resumed = train(tiny.train_config(tmp_path, steps=stopped_at + 1, t5=t5_dir))
    assert resumed["start_step"] == stopped_at and resumed["step"] == stopped_at + 1


def test_restore_onto_a_different_mesh(tmp_path):
    out = run_worker("restore_mesh", tmp_path)
    assert out["second_start"] == 2
    assert out["first"] == pytest.approx(out["ref"][:2], rel=1e-6)
    assert out["second"] == pytest.approx(out["ref"][2:], rel=1e-5)
