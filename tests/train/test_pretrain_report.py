"""launch/pretrain.py's closing report after a resume: what this call trained, and the
whole run's losses and plot (the trainer keeps the history in its checkpoints)."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "launch"))
import pretrain  # noqa: E402


def _summary(start, step, tmp_path=None):
    steps = list(range(1, step + 1))
    return {
        "workdir": str(tmp_path or "/tmp/run"),
        "start_step": start,
        "step": step,
        "trained_steps": step - start,
        "stopped": None,
        "losses": [5.0 - 0.1 * s for s in steps],
        "loss_steps": steps,
        "checkpoints": "/tmp/run/checkpoints",
        "policy": None,
        "tensorboard": None,
    }


def test_trained_line_says_what_this_call_did():
    assert pretrain.trained_line(_summary(0, 20)) == "trained 20 steps"
    assert pretrain.trained_line(_summary(15, 20)) == (
        "trained 5 steps (16-20; resumed from the checkpoint of step 15)"
    )
    assert "nothing left to train" in pretrain.trained_line(_summary(20, 20))


def test_report_and_plot_cover_the_whole_run(tmp_path, capsys):
    summary = _summary(15, 20, tmp_path)
    pretrain.report(summary)
    out = capsys.readouterr().out
    assert "trained 5 steps (16-20" in out
    assert "loss 4.9000 (step 1) -> 3.0000 (step 20)" in out
    plots = pretrain.write_plots(summary)
    assert Path(plots["loss curve"]).stat().st_size > 0
