"""Learning happens: the loss falls over a short run on expert-like fixture demonstrations,
and ``launch/pretrain.py`` (the README's first command) runs the demo preset."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gam_jax.train import train
from tests.train.conftest import ROOT, worker_env
from tests.train.test_checkpoints import rlds_config, sim_data  # noqa: F401  (fixture)


@pytest.mark.slow  # not yet seen passing on this machine: run with -m slow
def test_loss_falls_on_fixture_demonstrations(tmp_path, sim_data, t5_dir):  # noqa: F811
    cfg = rlds_config(tmp_path / "run", sim_data, tmp_path / "stats", t5_dir, steps=24)
    cfg = cfg.replace(checkpoint=cfg.checkpoint.__class__(every=24, async_save=False))
    out = train(cfg)
    losses = np.asarray(out["losses"])
    assert losses.shape == (24,) and np.all(np.isfinite(losses))
    assert losses[-6:].mean() < 0.7 * losses[:6].mean(), losses.round(3).tolist()


@pytest.mark.slow
def test_pretrain_with_no_arguments_runs_the_demo(tmp_path):
    """The real demo preset: demonstrations, training, checkpoint, summary (minutes)."""
    args = ["--workdir", str(tmp_path / "run"), "--data.data-dir", str(tmp_path / "data")]
    proc = subprocess.run(
        [sys.executable, "launch/pretrain.py", *args],
        cwd=ROOT,
        env=worker_env(1),
        capture_output=True,
        text=True,
        timeout=3600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "policy" in proc.stdout and (tmp_path / "run" / "summary.json").exists()
