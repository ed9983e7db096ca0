"""The record of bench/eval_scale.py, from the evaluator's results alone (no simulator, so
tests/bench/test_eval_scale.py can check it): progress fields after every batch, the deadline's
estimate of the next batch, and which runs may say complete or claim the issue's target."""

from __future__ import annotations

TARGET_S = 600.0  # the issue's budget: 2,000 episodes in 10 minutes on one H100
# phase name in gam_jax.sim.evaluator -> name in the record
PHASES = {
    "physics": "sim",
    "render": "render",
    "policy": "policy",
    "reset": "reset",
    "host": "host",
    "window": "window",
}


def split(phase_seconds: dict[str, float], wall: float) -> dict[str, float]:
    """Fractions of the evaluation's wall clock per phase (sim = physics, video frames
    included; window = observe + policy + physics fused, when ``--window`` is on)."""
    if wall <= 0:
        return {}
    return {PHASES.get(k, k): v / wall for k, v in phase_seconds.items()}


def progress(results: dict, chunk: int, wait_steps: int) -> dict:
    """The record's fields for an evaluation so far (``results``: the finished episodes, as
    :func:`gam_jax.sim.evaluator.run` hands them to its ``on_batch`` callback or returns
    them): episodes done, rates, split, per-call costs, success per suite."""
    from gam_jax.sim import evaluator, report

    r = evaluator.rates(results)
    t = results["timing"]
    calls = sum(-(-(s - wait_steps) // chunk) for s in t["batch_steps"])
    per_call = {
        f"{PHASES[k]}_ms_per_call": 1e3 * r["phase_seconds"][k] / calls
        for k in ("physics", "render", "policy")
        if k in r["phase_seconds"] and calls
    }
    suites = report.suite_rates(results) if len(results["task"]) else {}
    done = int(len(results["task"]))
    return {
        "episodes_done": done,
        "episodes_planned": int(results["planned_episodes"]),
        "batches_done": len(t["batch_seconds"]),
        "batch_seconds": list(t["batch_seconds"]),
        "policy_calls": calls,
        "rates": r,
        "split": split(r["phase_seconds"], r["seconds"]),
        **per_call,
        "success": {
            "overall": float(results["success"].mean()) if done else None,
            "suites": {
                k: {f: v[f] for f in ("success_rate", "successes", "episodes")}
                for k, v in suites.items()
            },
            "note": "random weights: ~0 % expected (a throughput run)",
        },
    }


def next_batch_need(last_seconds: float, last_limit: int, next_limit: int) -> float:
    """Seconds the next batch is expected to take: the last one's, scaled by the step limits
    (a batch runs until its longest task's limit: 448 steps with two_cubes_in_basket in it,
    160-240 without)."""
    return last_seconds * next_limit / max(last_limit, 1)


def is_issue_run(rec: dict) -> bool:
    """The issue's configuration: GAM-Giant, two 224 px views, >= 2,000 episodes at the
    tasks' own step limits (a rehearsal at other shapes is no claim about the target)."""
    c = rec.get("config", {})
    return (
        c.get("model") == "gam-giant"
        and c.get("image_size") == 224
        and c.get("views") == 2
        and c.get("max_steps") is None
        and (rec.get("episodes_planned") or 0) >= 2000
    )


def finish(rec: dict, total_s: float) -> dict:
    """``complete`` only when every planned episode ran and nothing failed; ``met_target``:
    a complete run of the issue's configuration inside its 10 minutes (None for any other
    configuration)."""
    done, planned = rec.get("episodes_done", 0), rec.get("episodes_planned")
    rec["complete"] = bool(
        planned and done == planned and not rec.get("stopped") and "error" not in rec
    )
    rec["total_s"] = total_s
    rec["target_s"] = TARGET_S
    rec["met_target"] = (rec["complete"] and total_s <= TARGET_S) if is_issue_run(rec) else None
    return rec
