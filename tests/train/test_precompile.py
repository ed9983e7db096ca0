"""gam_jax.train.precompile: the train step compiled beside the data's start-up is the one
the first step runs when the batch is the predicted one, and a wrong guess falls back."""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np

from gam_jax.train import precompile, train
from tests.train import tiny


def test_the_executable_is_used_only_for_the_predicted_batch(caplog):
    f = jax.jit(lambda s, b: s + b["x"].sum() * 2.0)
    spec = {"x": jax.ShapeDtypeStruct((4, 3), np.float32)}
    pre = precompile.Precompiled(f, jax.ShapeDtypeStruct((), np.float32), spec)
    x = np.arange(12, dtype=np.float32).reshape(4, 3)
    exe = pre.executable({"x": x})
    assert exe is not None and pre.seconds is not None
    assert float(exe(jnp.float32(1.0), {"x": x})) == float(f(jnp.float32(1.0), {"x": x})) == 133.0
    with caplog.at_level(logging.INFO, logger="gam_jax.train.precompile"):
        assert pre.executable({"x": x[:2]}) is None
        assert pre.executable({"x": x, "y": x}) is None
    assert "x: ((2, 3), 'float32') vs predicted ((4, 3), 'float32')" in caplog.text
    assert "y: ((4, 3), 'float32') vs predicted None" in caplog.text


def test_a_failed_early_compile_falls_back(caplog):
    def bad(*_):
        raise TypeError("not traceable")

    pre = precompile.Precompiled(jax.jit(bad), jax.ShapeDtypeStruct((), np.float32), {})
    with caplog.at_level(logging.WARNING, logger="gam_jax.train.precompile"):
        assert pre.executable({}) is None
    assert "not traceable" in caplog.text


def test_the_trainer_trains_the_same_either_way(tmp_path, t5_dir, monkeypatch, caplog):
    """The tiny run's batch is predicted (the early executable runs every step); with a
    wrong guess the jit compiles its own: the same losses to the bit."""
    cfg = tiny.train_config(tmp_path / "early", steps=2, t5=t5_dir)
    with caplog.at_level(logging.INFO, logger="gam_jax.train.precompile"):
        early = train(cfg)
    assert "not the predicted one" not in caplog.text
    real = precompile.predicted_batch

    def wrong(cfg, language, sharding):
        spec = real(cfg, language, sharding)
        d = spec["dataset_id"]  # traceable, but not what the loader gives
        spec["dataset_id"] = jax.ShapeDtypeStruct(d.shape, np.int16, sharding=sharding)
        return spec

    monkeypatch.setattr(precompile, "predicted_batch", wrong)
    from gam_jax.train import trainer

    monkeypatch.setattr(trainer, "predicted_batch", wrong)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="gam_jax.train.precompile"):
        late = train(tiny.train_config(tmp_path / "late", steps=2, t5=t5_dir))
    assert "dataset_id: " in caplog.text and "not the predicted one" in caplog.text
    assert early["losses"] == late["losses"] and len(early["losses"]) == 2


def test_a_plan_made_before_is_the_one_train_uses(tmp_path, t5_dir, monkeypatch):
    """``plan_step`` before the data exists (launch/pretrain.py: before the demonstrations):
    train() takes its compile instead of planning again, and plans anew for another config;
    the losses are a plain run's."""
    from gam_jax.train import trainer

    cfg = tiny.train_config(tmp_path / "planned", steps=2, t5=t5_dir)
    plan = trainer.plan_step(cfg)
    calls = []
    real = trainer.plan_step
    monkeypatch.setattr(trainer, "plan_step", lambda *a, **k: calls.append(a) or real(*a, **k))
    planned = train(cfg, plan=plan)
    assert calls == [] and plan.precompiled.seconds is not None
    other = tiny.train_config(tmp_path / "other", steps=2, t5=t5_dir)
    plain = train(other, plan=plan)  # another workdir: another config, its own plan
    assert len(calls) == 1 and calls[0][0] == other
    assert planned["losses"] == plain["losses"] and len(planned["losses"]) == 2
