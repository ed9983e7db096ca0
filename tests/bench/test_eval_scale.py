"""bench/eval_scale.py's record without the simulator (bench/eval_scale_record.py): the fields of
a run cut by its deadline and of a finished one, and which of them may claim the issue's
target."""

import json

import numpy as np
import pytest

from bench import eval_scale
from bench import eval_scale_record as record
from bench.stages import Stages
from gam_jax.sim import tasks

LIFT, DRAWER = tasks.TASK_NAMES.index("lift_can"), tasks.TASK_NAMES.index("open_drawer")


def _results(done: int, planned: int = 16) -> dict:
    """What evaluator.run hands on_batch after done / 4 batches of 4 worlds (16-step
    batches, chunk 4): nominal episodes first, then camera:3; every third one a success."""
    i = np.arange(done)
    batches = done // 4
    return {
        "task": np.where(i % 2, DRAWER, LIFT),
        "axis": np.where(i < planned // 2, -1, 0),
        "level": np.where(i < planned // 2, 0, 3),
        "success": i % 3 == 0,
        "length": np.full(done, 16),
        "failed": np.zeros(done, bool),
        "timing": {
            "num_envs": 4,
            "batch_seconds": [10.0] + [6.0] * (batches - 1),
            "batch_steps": [16] * batches,
            "phase_seconds": {"reset": 1.0, "render": 2.0, "policy": 5.0, "physics": 6.0},
            "recorded_video": True,
        },
        "planned_episodes": planned,
        "stopped": done < planned,
    }


def test_progress_of_a_partial_run():
    p = record.progress(_results(8), chunk=4, wait_steps=0)
    assert (p["episodes_done"], p["episodes_planned"], p["batches_done"]) == (8, 16, 2)
    assert p["policy_calls"] == 2 * 16 // 4
    assert p["rates"]["seconds"] == 16.0 and p["rates"]["episodes_per_hour"] == 3600 * 8 / 16
    assert p["split"] == pytest.approx(
        {"reset": 1 / 16, "render": 2 / 16, "policy": 5 / 16, "sim": 6 / 16, "host": 2 / 16}
    )
    assert p["sim_ms_per_call"] == pytest.approx(6000 / 8)
    s = p["success"]
    assert list(s["suites"]) == ["nominal"]  # camera:3 has not started
    assert s["suites"]["nominal"] == {"success_rate": 3 / 8, "successes": 3, "episodes": 8}
    assert s["overall"] == 3 / 8


def _rec(tmp_path, results, **config):
    run = Stages(tmp_path / eval_scale.RECORD)
    rec = run.new_record(name="eval_scale", config=config, stopped=None)
    rec.update(record.progress(results, chunk=4, wait_steps=0))
    return run, rec


def test_a_run_stopped_by_its_deadline_is_never_complete(tmp_path):
    run, rec = _rec(tmp_path, _results(8), model="gam-tiny")
    rec["stopped"] = "deadline: 30 s left after batch 2, batch 3 needs ~40 s"
    record.finish(rec, total_s=100.0)
    run.save()
    back = json.loads((tmp_path / eval_scale.RECORD).read_text())[0]
    assert back["complete"] is False and back["episodes_done"] == 8
    assert back["stopped"].startswith("deadline") and back["met_target"] is None
    rec["stopped"] = None  # whatever did or did not say why: 8 of 16 is not the run
    assert record.finish(rec, total_s=100.0)["complete"] is False


def test_only_the_issue_configuration_claims_the_target(tmp_path):
    giant = {"model": "gam-giant", "image_size": 224, "views": 2, "max_steps": None}
    _, rec = _rec(tmp_path, _results(16), model="gam-tiny")
    assert record.finish(rec, 100.0)["complete"] and rec["met_target"] is None
    _, rec = _rec(tmp_path, _results(16), **giant)
    rec["episodes_planned"] = rec["episodes_done"] = 2000
    assert record.finish(rec, 590.0)["met_target"] is True
    assert record.finish(rec, 610.0)["met_target"] is False
    rec["error"] = "evaluate: RuntimeError: out of memory"
    assert record.finish(rec, 590.0)["complete"] is False and rec["met_target"] is False


def test_next_batch_scales_with_its_step_limit():
    assert record.next_batch_need(100.0, 448, 240) == pytest.approx(100 * 240 / 448)
    assert record.next_batch_need(100.0, 240, 240) == 100.0


def test_bad_sizes_are_refused_by_name(capsys):
    with pytest.raises(SystemExit):
        eval_scale.parse(["--num-envs", "0"])
    assert "--num-envs must be >= 1, got 0" in capsys.readouterr().err
