"""Learning happens: the loss falls over a short run on expert-like fixture demonstrations,
and ``launch/pretrain.py`` (the README's first command) runs the demo preset end to end:
demonstrations, training, the simulator's success table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gam_jax.sim import tasks
from gam_jax.train import get_config, train
from tests.train.conftest import ROOT, worker_env
from tests.train.test_checkpoints import rlds_config, sim_data  # noqa: F401  (fixture)


def test_loss_falls_on_fixture_demonstrations(tmp_path, sim_data, t5_dir):  # noqa: F811
    cfg = rlds_config(tmp_path / "run", sim_data, tmp_path / "stats", t5_dir, steps=40)
    cfg = cfg.replace(checkpoint=cfg.checkpoint.__class__(every=40, async_save=False))
    out = train(cfg)
    losses = np.asarray(out["losses"])
    assert losses.shape == (40,) and np.all(np.isfinite(losses))
    # Means over 8 steps (batch-to-batch noise is ~15%, that of an 8-step mean ~0.1): seen
    # here 4.36 -> 3.08 (-29%, flat from step ~20 on this 4-episode fixture); >= 20% asked.
    assert losses[-8:].mean() < 0.8 * losses[:8].mean(), losses.round(3).tolist()


@pytest.mark.slow
@pytest.mark.timeout(3700)
def test_pretrain_with_no_arguments_runs_the_demo(tmp_path):
    """The real demo preset: demonstrations, training, checkpoint, then the final MJX
    evaluation (nominal + camera:3): the printed success table carries report.json's
    numbers, and every file it names exists (about 15 minutes on 2 quiet cores)."""
    work = tmp_path / "run"
    args = ["--workdir", str(work), "--data.data-dir", str(tmp_path / "data")]
    # The user's command as it runs outside the suite: without tests/conftest.py's XLA -O0
    # (with it the demo took 4.6 s a step on a quiet host, 2.4 s without it under load 5).
    env = worker_env(1)
    env["XLA_FLAGS"] = env["XLA_FLAGS"].replace("--xla_backend_optimization_level=0", "")
    proc = subprocess.run(
        [sys.executable, "launch/pretrain.py", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=3600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = proc.stdout
    assert "policy" in out and (work / "summary.json").exists()
    report = json.loads((work / "eval" / "report.json").read_text())
    suites = report["suites"]
    assert list(suites) == ["nominal", "camera:3"]
    n_tasks, per_task = len(tasks.TASK_NAMES), get_config("demo").eval.final_episodes
    assert all(s["episodes"] == per_task * n_tasks for s in suites.values())
    assert all(len(s["per_task"]) == n_tasks for s in suites.values())
    # The table: a header with both suites, a row per task, the means as printed numbers.
    lines = out.splitlines()
    header = [i for i, line in enumerate(lines) if line.split() == ["task", "nominal", "camera:3"]]
    # Two tables follow the demonstrations' own per-task lines: the success rates, then
    # their 95 % intervals under the same header.
    assert len(header) >= 2, out[-3000:]
    lines = lines[header[-2] : header[-1]]
    mean = next(line.split()[2:] for line in lines if line.startswith("all tasks"))
    assert mean == [f"{100 * s['success_rate']:.0f}%" for s in suites.values()]
    for name in tasks.TASK_NAMES:
        row = next(line.split() for line in lines if line.split()[:1] == [name])
        assert row[1:] == [f"{100 * s['per_task'][name]:.0f}%" for s in suites.values()]
    files = report["files"]
    for key in ("report", "video", "still"):
        assert Path(files[key]).stat().st_size > 0 and files[key] in out, key
    loss_png = work / "plots" / "loss.png"
    assert loss_png.stat().st_size > 0 and str(loss_png) in out
    assert list((work / "tb").glob("events.out.tfevents.*"))
    stages = json.loads((work / "report.json").read_text())["stages_s"]
    assert set(stages) == {"demonstrations", "training", "evaluation"}
    print("stage wall times (s):", {k: round(v) for k, v in stages.items()})
