"""The evaluation loop on tiny worlds (3 envs, 16 px; one worker process, ~3 min on 2
loaded cores): wait steps, level-0 noise, the compiled window against the per-chunk path,
rates in report.json, device arrays handed to device policies."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

WORKER = Path(__file__).with_name("_eval_worker.py")


@pytest.fixture(scope="module")
def meta(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_worker")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.run(
        [sys.executable, str(WORKER), str(out)], capture_output=True, text=True, timeout=1500,
        env=env,
    )  # fmt: skip
    if proc.returncode != 0 or not (out / "eval.json").exists():
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-40:])
        raise RuntimeError(f"eval worker failed (exit {proc.returncode}):\n{tail}")
    return json.loads((out / "eval.json").read_text())


def test_wait_steps_are_outside_the_episode(meta):
    s = meta["settle"]
    assert s["t"] == [0, 0, 0] and s["length"] == [0, 0, 0]
    assert not any(s["success"]) and not any(s["done"])
    assert s["q_cmd_change"] == 0.0  # the no-op holds the arm command exactly
    # Objects are placed resting: 10 wait steps move them by about a millimetre at most.
    assert s["max_object_shift_m"] < 0.005


def test_noise_at_level_zero_is_none(meta):
    q, m = meta["noise_quiet"], meta["noise_mixed"]
    assert q["noise_std"] == [0.0, 0.0, 0.0] and q["max_abs_diff_per_world"] == [0, 0, 0]
    # Beside a noisy world (level 5: std 20) the level-0 worlds stay the clean frames.
    assert m["noise_std"] == [0.0, 0.0, 20.0] and m["max_abs_diff_per_world"][:2] == [0, 0]
    assert m["std_per_world"][2] == pytest.approx(20.0, rel=0.15)  # clipping at 0 / 255


def test_compiled_window_equals_the_per_chunk_path(meta):
    w = meta["window_vs_chunks"]
    assert w["t"] == [[24, 24, 24], [24, 24, 24]] and w["bad"] == [False] * 3
    assert w["max_qpos_moved"] > 0.05  # the policy moved the arm
    assert w["max_qpos_diff"] == 0.0  # bit for bit on the CPU
    a, b = meta["runs"]["per_chunk"], meta["runs"]["window"]
    assert a["success"] == b["success"] and a["lengths"] == b["lengths"] == [24.0]


def test_rates_in_the_report(meta):
    for label, run in meta["runs"].items():
        r = run["rates"]
        assert "rates" in run["report_has"] and "per_perturbation_ci95" in run["report_has"]
        # 2 batches of 3 worlds, 4 wait + 24 control steps each: 6 x 28 world-steps.
        assert (r["episodes"], r["batches"], r["num_envs"]) == (6, 2, 3)
        assert r["env_steps"] == 2 * 3 * 28 and r["episode_steps"] == 6 * 24
        assert r["env_steps_per_s"] == pytest.approx(r["env_steps"] / r["seconds"])
        assert r["episodes_per_hour"] == pytest.approx(3600 * 6 / r["seconds"])
        assert r["steady"]["episodes"] == 3 and r["steady"]["env_steps"] == 84
        phases = r["phase_seconds"]
        assert sum(phases.values()) == pytest.approx(r["seconds"], rel=1e-6)
        assert all(v >= 0 for v in phases.values())
        want = {"reset", "physics", "render", "policy", "host"} | (
            {"window"} if label == "window" else set()
        )
        assert set(phases) == want, phases
        assert run["protocol"]["wait_steps"] == 4 and run["protocol"]["crop_area"] == 0.9
        assert "episodes/hour" in run["lines"][-1] and "env-steps/s" in run["lines"][-1]
    # The windowed run spends its loop in the fused phase (the last single chunk of each
    # batch goes the per-chunk way: render / policy / physics).
    ph = meta["runs"]["window"]["rates"]["phase_seconds"]
    assert ph["window"] > ph["policy"]


def test_device_policies_get_device_arrays(meta):
    assert meta["types_device"] == ["ArrayImpl"]
    assert meta["types_host"] == ["ndarray"]


@pytest.fixture(scope="module")
def gam_window(tmp_path_factory):
    """A GAM policy (gam-small, random weights, 28 px) on 2 worlds: ~2.5 min."""
    pytest.importorskip("transformers")
    out = tmp_path_factory.mktemp("gam_window")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}
    worker = WORKER.with_name("_gam_window_worker.py")
    proc = subprocess.run(
        [sys.executable, str(worker), str(out)], capture_output=True, text=True, timeout=1500,
        env=env, cwd=Path(__file__).resolve().parents[2],
    )  # fmt: skip
    if proc.returncode != 0 or not (out / "gam_window.json").exists():
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-40:])
        raise RuntimeError(f"GAM window worker failed (exit {proc.returncode}):\n{tail}")
    return json.loads((out / "gam_window.json").read_text())


def test_gam_policy_in_the_compiled_window(gam_window):
    """3 chunks of a GAM policy in one compiled window against 3 host calls: the same steps,
    the policy's clock advanced alike, actions equal to float32 rounding (the window
    normalises in float32 on the device, act() in float64 on the host)."""
    g = gam_window
    assert g["t_host"] == g["t_window"] == 3 and g["steps"] == [[12, 12], [12, 12]]
    assert g["bad"] == [False, False]
    assert g["first_chunk_action_diff"] <= 1e-5 * g["first_chunk_action_scale"]
    # The exact check is the first chunk's actions (above). Later chunks act on states that
    # diverged by that rounding through 24 contact-rich physics steps: 1.7e-3 was seen once
    # (2026-12-23, same code), so the bound is 5e-3, a tenth of how far the arm moved.
    assert g["max_qpos_moved"] > 0.05 and g["max_qpos_diff"] < 5e-3
    a, b = g["runs"]["0"], g["runs"]["2"]
    assert a["success"] == b["success"] and a["length"] == b["length"] == [12, 12]
    assert "window" in b["phases"] and "window" not in a["phases"]
