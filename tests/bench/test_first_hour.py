"""bench/first_hour.py: records of a finished run, and of one the time budget cut before any
evaluation (the device call must still bring back what happened)."""

import json

from bench import first_hour

ENV = {"device": "test-cpu"}


def _run_dir(tmp_path, *, stopped=None, with_eval=True, pretrain_suites=True):
    run = tmp_path / "run"
    (run / "eval").mkdir(parents=True)
    cfg = {
        "name": "first-hour-gpu",
        "steps": 3000,
        "batch_size": 64,
        "model": {"image_size": 84, "loss": {"lambda_feat": 1.0, "lambda_depth": 0.5}},
        "data": {"backend": "grain"},
        "eval": {"final_perturb": ["camera:3"]},
    }
    (run / "config.json").write_text(json.dumps(cfg))
    (run / "summary.json").write_text(json.dumps({"step": 1234, "stopped": stopped}))
    suites = {
        "nominal": {
            "axis": "none",
            "level": 0,
            "success_rate": 0.8,
            "episodes": 10,
            "per_task": {"lift_can": 0.8},
        },
        "camera:3": {
            "axis": "camera",
            "level": 3,
            "success_rate": 0.5,
            "episodes": 10,
            "per_task": {"lift_can": 0.5},
        },
    }
    report = {
        "stages_s": {"demonstrations": 60.0, "training": 120.0},
        "suites": suites if pretrain_suites else None,
    }
    (run / "report.json").write_text(json.dumps(report))
    if with_eval:
        ev = {"suites": suites, "checkpoint": str(run / "policy_1234"), "args": {"seed": 1}}
        (run / "eval" / "report.json").write_text(json.dumps(ev))
    return run


def test_records_of_a_finished_run(tmp_path):
    recs = first_hour.records(_run_dir(tmp_path), "full", ENV)
    assert [(r["suite"], r["level"], r["success_rate"]) for r in recs] == [
        ("nominal", 0, 0.8),
        ("camera", 3, 0.5),
    ]
    r = recs[0]
    assert r["steps"] == 1234 and r["stopped"] is None and r["train_minutes"] == 2.0
    assert r["evaluated_by"].startswith("launch/pretrain.py") and r["data_backend"] == "grain"
    assert "missing" not in r


def test_records_when_the_budget_stopped_training(tmp_path):
    run = _run_dir(tmp_path, stopped="SIGTERM", pretrain_suites=False)
    recs = first_hour.records(run, "full", ENV)
    assert recs[0]["stopped"] == "SIGTERM" and recs[0]["success_rate"] == 0.8
    assert recs[0]["evaluated_by"].startswith("launch/evaluate.py")


def test_records_without_any_evaluation(tmp_path):
    run = _run_dir(tmp_path, stopped="SIGTERM", with_eval=False, pretrain_suites=False)
    out = tmp_path / "records.json"
    assert first_hour.main([str(run), "--out", str(out), "--variant", "no-future-losses"]) == 0
    recs = json.loads(out.read_text())
    assert [(r["suite"], r["level"]) for r in recs] == [("nominal", 0), ("camera", 3)]
    assert all(r["success_rate"] is None and r["episodes"] == 0 for r in recs)
    assert recs[0]["missing"] == [str(run / "eval" / "report.json")]
    assert recs[0]["steps"] == 1234 and recs[0]["variant"] == "no-future-losses"


def test_records_of_a_run_that_wrote_nothing(tmp_path):
    recs = first_hour.records(tmp_path / "nothing", "full", ENV)
    assert [r["suite"] for r in recs] == ["nominal"] and recs[0]["success_rate"] is None
    assert len(recs[0]["missing"]) == 4


def test_a_summary_older_than_the_evaluated_policy_is_not_reported_as_its_step(tmp_path):
    # A resumed run that crashed writes no summary.json: the earlier call's (step 1) stays.
    run = _run_dir(tmp_path, stopped="SIGTERM")
    (run / "summary.json").write_text(json.dumps({"step": 1, "stopped": "SIGTERM"}))
    r = first_hour.records(run, "full", ENV)[0]
    assert r["policy_step"] == 1234 and r["steps"] == 1234 and r["stale_summary_step"] == 1
    assert r["stopped"].startswith("unknown")
    # ... and a current summary is taken as it is.
    r = first_hour.records(_run_dir(tmp_path / "b", stopped="SIGTERM"), "full", ENV)[0]
    assert r["steps"] == 1234 and r["stopped"] == "SIGTERM" and "stale_summary_step" not in r


def test_training_scene_records_follow_the_fresh_ones(tmp_path):
    run = _run_dir(tmp_path)
    (run / "eval_demo_layouts").mkdir()
    train = {
        "suites": {
            "nominal": {
                "axis": "none",
                "level": 0,
                "success_rate": 1.0,
                "episodes": 10,
                "per_task": {"lift_can": 1.0},
            }
        },
        "args": {"seed": 0, "demo_layouts": True},
    }
    (run / "eval_demo_layouts" / "report.json").write_text(json.dumps(train))
    recs = first_hour.records(run, "full", ENV)
    assert [(r["suite"], r["scenes"], r["success_rate"], r["eval_seed"]) for r in recs] == [
        ("nominal", "fresh", 0.8, 1),
        ("camera", "fresh", 0.5, 1),
        ("nominal", "training", 1.0, 0),
    ]
    assert "(training scenes)" in first_hour.line(recs[2])
    assert "training" not in first_hour.line(recs[0])


def test_eval_args_are_the_final_evaluations_and_the_newest_policy(tmp_path):
    """device_first_hour.sh and device_reevaluate.sh evaluate with these flags: the run's
    final-evaluation settings, and the policy directory of the highest step (not the last
    in name order: policy_900 < policy_1000)."""
    import dataclasses

    from gam_jax.train.config import get_config
    from gam_jax.utils.config import to_dict

    cfg = get_config("first-hour-gpu")
    cfg = cfg.replace(eval=dataclasses.replace(cfg.eval, final_episodes=3, num_envs=7))
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(to_dict(cfg)))
    assert first_hour.newest_policy(run) is None
    for step in (900, 1000):
        (run / f"policy_{step}").mkdir()
    (run / "policy_notes").mkdir()
    assert first_hour.newest_policy(run) == run / "policy_1000"
    final, scenes = first_hour.eval_args(run)
    assert (
        final
        == (
            "--suite all --episodes 3 --num-envs 7 --seed 1 --video-envs 16 --perturb camera:3"
        ).split()
    )
    assert (
        scenes
        == (
            "--suite all --episodes 3 --num-envs 7 --seed 0 --video-envs 0 --demo-layouts "
            "--demo-suite all"
        ).split()
    )
