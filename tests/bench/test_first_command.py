"""bench/first_command.py: the README's first-command figures from a run's files."""

import json

import pytest

from bench.first_command import figures, main, sentence


def test_figures_from_report_and_summary(tmp_path, capsys):
    (tmp_path / "report.json").write_text(json.dumps({
        "stages_s": {"demonstrations": 170.2, "training": 234.0, "evaluation": 342.4},
        "stages_cpu_s": {"training": 300.0}, "loadavg_end": [1.2, 1.5, 1.7],
        "suites": {"nominal": {"successes": 3, "episodes": 10, "success_rate": 0.3},
                   "camera:3": {"successes": 0, "episodes": 10, "success_rate": 0.0}},
    }))  # fmt: skip
    steps = list(range(1, 101))
    (tmp_path / "summary.json").write_text(
        json.dumps({"loss_steps": steps, "losses": [10.0 - 0.05 * s for s in steps]})
    )
    f = figures(tmp_path)
    assert f["losses"] == pytest.approx({1: 9.95, 11: 9.45, 61: 6.95, 100: 5.0})
    assert f["suites"] == {"nominal": (3, 10), "camera:3": (0, 10)}
    text = sentence(f)
    assert "12.4 minutes" in text and "9.9500 at step 1" in text and "nominal: 3 of 10" in text
    assert main([str(tmp_path / "missing")]) == 2
    assert "error:" in capsys.readouterr().err
