"""The trainer on the device data backend: it trains from episode records decoded into the
device's memory (the rotation and jitter in the step), and a run stopped and resumed gives
the uninterrupted run's losses, step for step (the stream is a function of the step)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from gam_jax.data.augment import AugmentConfig
from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.sim_records import SimRecordWriter
from gam_jax.data.window import WindowConfig
from gam_jax.train import train
from tests.train import tiny
from tests.train.test_grain_sigterm import S, _steps


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    root = tmp_path_factory.mktemp("device_records")
    with SimRecordWriter(root, "gam_sim", image_size=S, episodes_per_shard=2) as w:
        for k, T in enumerate((14, 12, 16)):
            w.add_episode(f"episode_{k}", _steps(T, k), language="lift the can")
    return root


def _cfg(workdir, records, t5_dir, **kw):
    m = tiny.model(depth_loss=True)
    data = DataConfig(
        mixture=MixtureConfig(datasets=("gam_sim",), gam_sim_weight=1.0),
        data_dir=str(records),
        backend="device",
        augment=dataclasses.replace(AugmentConfig(image_size=m.image_size), on_device=True),
        window=WindowConfig(H=m.history, C=m.chunk),
        resume="exact",
    )
    return tiny.train_config(workdir, depth_loss=True, source="rlds", data=data, t5=t5_dir, **kw)


# Slow (84 s on 2 loaded cores: three runs compile the step); the default suite keeps the
# loader's own exact resume (tests/data/test_device_loader.py).
@pytest.mark.slow
def test_trains_and_resumes_exactly(tmp_path, records, t5_dir):
    whole = train(_cfg(tmp_path / "whole", records, t5_dir))
    assert whole["step"] == 4 and np.all(np.isfinite(whole["losses"]))
    first = train(_cfg(tmp_path / "cut", records, t5_dir), stop_after=2)
    assert first["stopped"] == "stop_after" and first["step"] == 2
    state = json.loads(next((tmp_path / "cut").rglob("loader.json")).read_text())
    assert state["backend"] == "device" and state["step"] == 2
    rest = train(_cfg(tmp_path / "cut", records, t5_dir))
    assert rest["start_step"] == 2 and rest["step"] == 4
    np.testing.assert_allclose(rest["losses"], whole["losses"], rtol=1e-5)
    cfg = json.loads((tmp_path / "cut" / "config.json").read_text())
    assert cfg["data"]["backend"] == "device"


def test_logs_the_loss_of_held_out_episodes(tmp_path, records, t5_dir, capsys):
    cfg = _cfg(tmp_path / "h", records, t5_dir)
    cfg = cfg.replace(
        data=dataclasses.replace(cfg.data, holdout=0.34),  # 1 of the 3 episodes
        log=dataclasses.replace(cfg.log, holdout_every=2, holdout_batches=2),
    )
    out = train(cfg)
    assert out["step"] == 4 and np.all(np.isfinite(out["losses"]))
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "held-out episodes" in ln]
    assert [ln.split(" at step ")[1].split(":")[0] for ln in lines] == ["2", "4"]
    values = [float(ln.split("loss_action ")[1].split()[0]) for ln in lines]
    assert all(np.isfinite(v) and v > 0 for v in values)
    # summary.json keeps the curve, held-out and fixed training batches, as printed.
    h = json.loads((tmp_path / "h" / "summary.json").read_text())["holdout"]
    assert h["steps"] == [2, 4]
    np.testing.assert_allclose(h["holdout/loss_action"], values, rtol=1e-3)
    train_values = [float(ln.split("loss_action ")[2].split()[0]) for ln in lines]
    np.testing.assert_allclose(h["holdout/train_loss_action"], train_values, rtol=1e-3)
    assert h["holdout/train_loss_action"] != h["holdout/loss_action"]


def test_the_held_out_loss_compiled_early_is_the_jits(
    tmp_path, records, t5_dir, monkeypatch, caplog
):
    """The held-out loss compiles in a thread from the trainer's start (not at its first
    evaluation); its values are those of the jit compiling at the first call."""
    import logging

    from gam_jax.train import holdout as holdout_lib

    cfg = _cfg(tmp_path / "early", records, t5_dir)
    cfg = cfg.replace(
        data=dataclasses.replace(cfg.data, holdout=0.34),
        log=dataclasses.replace(cfg.log, holdout_every=2, holdout_batches=2),
    )
    with caplog.at_level(logging.INFO, logger="gam_jax.train.precompile"):
        early = train(cfg)["holdout"]
    assert "held-out loss" not in caplog.text  # neither failed nor mismatched

    class Late:  # no early executable: the jit compiles at the first evaluation
        def __init__(self, *a, **k):
            pass

        def executable(self, batch):
            return None

    monkeypatch.setattr(holdout_lib, "Precompiled", Late)
    late = train(cfg.replace(workdir=str(tmp_path / "late")))["holdout"]
    assert early.keys() == late.keys() and early["steps"] == [2, 4]
    for k in early:
        np.testing.assert_allclose(early[k], late[k], rtol=1e-6, err_msg=k)
