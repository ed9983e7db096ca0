"""Heavier simulator checks (``pytest -m slow tests/sim``): expert success >= 95 % per task
over 10 episodes each for both robots, and the evaluation command line end to end."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gam_jax.sim import assets, tasks
from tests.sim.conftest import run_worker

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["robosuite", "menagerie"])
def test_expert_success_at_least_95_percent(robot, tmp_path):
    if robot == "menagerie":
        try:
            assets.menagerie_panda()
        except FileNotFoundError as e:
            pytest.skip(str(e))
    _, meta = run_worker(tmp_path, "--envs", "50", "--episodes", "10", "--robot", robot)
    per_task = meta["expert_summary"]["per_task"]
    assert set(per_task) == set(tasks.TASK_NAMES)
    low = {k: v["success"] for k, v in per_task.items() if v["success"] < 0.95}
    assert not low, low


@pytest.mark.slow
def test_evaluate_command_line(tmp_path):
    """4 episodes asked of 64 worlds: 4 are simulated and filmed (each tile a different
    episode, no padded copies), and Warp's kernel-load lines stay hidden."""
    import numpy as np
    from PIL import Image

    out = tmp_path / "eval"
    cmd = [
        sys.executable,
        str(ROOT / "launch/evaluate.py"),
        "random",
        "--suite",
        "lift_can",
        "--episodes",
        "2",
        "--num-envs",
        "64",
        "--image-size",
        "32",
        "--video-envs",
        "8",
        "--video-size",
        "16",
        "--out",
        str(out),
        "--perturb",
        "noise:5",
    ]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1500, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "load on device" not in proc.stdout + proc.stderr  # Warp quiet without --verbose
    report = json.loads((out / "report.json").read_text())
    assert report["episodes"] == 4 and set(report["per_perturbation"]) == {"none", "noise"}
    assert report["num_envs"] == 4
    assert report["per_task"]["lift_can"]["mean_length"] == tasks.TASKS["lift_can"].max_steps
    assert (out / "rollouts.mp4").stat().st_size > 1000
    big = np.asarray(Image.open(out / "rollouts.png").convert("RGB"))
    f = -(-800 // 40)  # the still is enlarged by whole factors to >= 800 px (STILL_MIN_WIDTH)
    assert big.shape == (40 * f, 40 * f, 3)  # 4 tiles of 16 px + 2 px frames, 2 x 2
    png = big[::f, ::f]
    tiles = [
        png[r * 20 + 2 : r * 20 + 18, c * 20 + 2 : c * 20 + 18] for r in (0, 1) for c in (0, 1)
    ]
    for i in range(4):
        for j in range(i):
            assert not np.array_equal(tiles[i], tiles[j]), (i, j)


@pytest.mark.slow
def test_evaluate_a_saved_gam_policy(tmp_path):
    """A policy directory (gam-small, random weights, 28 px) through launch/evaluate.py."""
    pytest.importorskip("transformers")
    from gam_jax.policy import save_policy
    from tests.policy import tiny

    cfg, params = tiny.config_and_params(chunk=4)
    policy_dir = save_policy(
        tmp_path / "policy", cfg, params, tiny.ACTION_STATS, tiny.PROPRIO_STATS,
        t5=tiny.write_t5(tmp_path / "t5"), tokenizer="bytes", bundle_t5=True,
    )  # fmt: skip
    out = tmp_path / "eval"
    # --image-size and --chunk left out: the policy's own (28 px, 4) are used.
    args = ["--suite", "lift_can", "--episodes", "2", "--num-envs", "8"]
    args += ["--video-envs", "0", "--out", str(out)]
    cmd = [sys.executable, str(ROOT / "launch/evaluate.py"), str(policy_dir), *args]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1500, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["episodes"] == 2 and report["checkpoint"] == str(policy_dir)
    assert (report["num_envs"], report["image_size"], report["chunk"]) == (2, tiny.S, 4)
    assert 0 < report["per_task"]["lift_can"]["mean_length"] <= tasks.TASKS["lift_can"].max_steps
    # A policy that sees other image sizes is refused with the size to use.
    bad = subprocess.run(
        [*cmd[:3], "--image-size", "32", "--out", str(out)], capture_output=True, text=True,
        timeout=600, env=env, cwd=ROOT,
    )  # fmt: skip
    assert bad.returncode != 0 and f"--image-size {tiny.S}" in bad.stdout + bad.stderr
