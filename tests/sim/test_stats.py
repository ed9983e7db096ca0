"""Wilson score intervals against values computed by hand, and where reports carry them."""

import math

import numpy as np
import pytest

from gam_jax.sim import evaluator, perturb, report, stats, tasks

Z2 = stats.Z95**2  # 3.841459


@pytest.mark.parametrize(
    "k, n, low, high",
    [
        # k = n: low = n / (n + z^2) = 10 / 13.841459; high exactly 1.
        (10, 10, 0.722467, 1.0),
        # k = 0: high = z^2 / (n + z^2) = 3.841459 / 13.841459.
        (0, 10, 0.0, 0.277533),
        # 5 / 10: centre 0.5, half = z / 1.384146 * sqrt(0.025 + 0.009604) = 0.263407.
        (5, 10, 0.236593, 0.763407),
        # 1 / 50: centre (0.02 + 0.038415) / 1.076829 = 0.054247, half 0.050707.
        (1, 50, 0.003539, 0.104954),
        # 45 / 50 (LIBERO's 50 trials at 90 %): centre 0.871460, half 0.085064.
        (45, 50, 0.786398, 0.956524),
    ],
)
def test_wilson_interval_hand_computed(k, n, low, high):
    lo, hi = stats.wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=2e-6) and hi == pytest.approx(high, abs=2e-6)


def test_wilson_closed_forms_at_the_ends():
    for n in (1, 3, 50, 500):
        assert stats.wilson_interval(n, n) == (pytest.approx(n / (n + Z2)), 1.0)
        assert stats.wilson_interval(0, n) == (0.0, pytest.approx(Z2 / (n + Z2)))


def test_wilson_rejects_bad_counts_and_no_trials_is_nan():
    with pytest.raises(ValueError, match="need 0 <= successes <= trials, got 4 of 3"):
        stats.wilson_interval(4, 3)
    assert all(math.isnan(x) for x in stats.wilson_interval(0, 0))


def _results():
    names = ["lift_can"] * 4 + ["open_drawer"] * 4
    cam = perturb.AXES.index("camera")
    return {
        "task": tasks.task_ids(names * 2),
        "axis": np.array([perturb.NONE] * 8 + [cam] * 8, np.int32),
        "level": np.array([0] * 8 + [3] * 8, np.int32),
        "success": np.array([1, 1, 1, 1, 0, 1, 0, 0] + [0] * 6 + [1, 0], bool),
        "length": np.full(16, 50),
        "failed": np.zeros(16, bool),
    }


def test_reports_carry_the_intervals():
    res = _results()
    suites = report.suite_rates(res)
    nom, cam = suites["nominal"], suites["camera:3"]
    assert (nom["successes"], nom["episodes"]) == (5, 8)
    assert nom["ci95"] == pytest.approx(stats.wilson_interval(5, 8))
    assert nom["per_task_ci95"]["lift_can"] == pytest.approx([0.510109, 1.0], abs=1e-6)  # 4 / 4
    assert cam["per_task_ci95"]["open_drawer"] == pytest.approx(stats.wilson_interval(1, 4))
    s = evaluator.summarize(res)
    assert s["success_ci95"] == pytest.approx(stats.wilson_interval(6, 16))
    assert s["per_task"]["lift_can"]["ci95"] == pytest.approx(stats.wilson_interval(4, 8))
    assert s["per_perturbation_ci95"]["camera"]["3"] == pytest.approx(stats.wilson_interval(1, 8))


def test_printed_tables_show_the_intervals():
    res = _results()
    rep = {**evaluator.summarize(res), "suites": report.suite_rates(res)}
    lines = report.summary_lines(rep)
    # 6 / 16: centre (0.375 + 0.120046) / 1.240091 = 0.399202, half 0.214388.
    assert lines[0].startswith("success 0.375 (95% CI 0.185-0.614) over 16 episodes")
    ci_rows = {r.split()[0]: r.split()[1:] for r in lines[2].splitlines()[1:]}
    assert ci_rows["task"] == ["nominal", "camera:3"]
    assert ci_rows["lift_can"] == ["51-100", "0-49"]  # 4 / 4 and 0 / 4
    assert ci_rows["all"] == ["tasks", "31-86", "2-47"]  # 5 / 8 and 1 / 8
    # The success table itself keeps one number per cell.
    rows = {r.split()[0]: r.split()[1:] for r in lines[1].splitlines()}
    assert rows["lift_can"] == ["100%", "0%"]
