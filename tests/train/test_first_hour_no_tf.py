"""The first-hour recipe without TensorFlow: ``launch/pretrain.py --preset first-hour-gpu`` at
the smallest size in a subprocess where ``import tensorflow`` fails (``bench/no_tensorflow``'s
sitecustomize hides it from every process of the run, make_demos' included), as on the GPU
device image: demonstrations written as episode records, training through the device backend,
the final MJX evaluation, then ``bench/first_hour.py``'s records. Several minutes on 2 cores
(Warp's CPU kernels, XLA compiles of the step and the policy): marked slow."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.train.conftest import ROOT, worker_env

NO_TF = ROOT / "bench" / "no_tensorflow"

SMALLEST = [
    "--steps", "2",
    "--batch-size", "2",
    "--model.image-size", "28",
    "--demos.image-size", "28",
    "--demos.suite", "lift_can",
    "--demos.episodes", "2",
    "--demos.num-envs", "2",
    "--eval.final-suite", "lift_can",
    "--eval.final-episodes", "1",
    "--eval.num-envs", "2",
    "--eval.final-video-envs", "0",
    "--log.every", "1",
    "--log.depth-image-every", "0",
]  # fmt: skip


def _env(log) -> dict:
    env = worker_env(1, GAM_NO_TF_LOG=str(log))
    env["PYTHONPATH"] = os.pathsep.join([str(NO_TF), str(ROOT)])
    return env


def test_blocker_hides_tensorflow(tmp_path):
    """The environment the slow test runs in: TensorFlow cannot be imported or found."""
    code = (
        "import importlib.util, sys\n"
        "assert importlib.util.find_spec('tensorflow') is None\n"
        "try:\n    import tensorflow_datasets\nexcept ModuleNotFoundError:\n    sys.exit(0)\n"
        "sys.exit('tensorflow_datasets imported')\n"
    )
    log = tmp_path / "attempts.log"
    proc = subprocess.run([sys.executable, "-c", code], env=_env(log), cwd=tmp_path)
    assert proc.returncode == 0
    assert "tensorflow_datasets" in log.read_text()


@pytest.mark.slow
@pytest.mark.timeout(3000)
def test_first_hour_preset_without_tensorflow(tmp_path):
    work, data, log = tmp_path / "run", tmp_path / "data", tmp_path / "attempts.log"
    cmd = [sys.executable, "launch/pretrain.py", "--preset", "first-hour-gpu"]
    cmd += ["--workdir", str(work), "--data.data-dir", str(data), *SMALLEST]
    proc = subprocess.run(
        cmd, cwd=ROOT, env=_env(log), capture_output=True, text=True, timeout=2900
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-4000:]
    # The demonstrations are episode records, nothing of RLDS / TFRecord was written.
    assert list(data.glob("gam_sim/*/gam_episodes.json")), sorted(map(str, data.rglob("*")))
    assert not list(data.rglob("*.tfrecord*")) and not list(data.rglob("dataset_info.json"))
    cfg = json.loads((work / "config.json").read_text())
    assert cfg["data"]["backend"] == "device" and cfg["name"] == "first-hour-gpu"
    summary = json.loads((work / "summary.json").read_text())
    assert summary["step"] == 2 and summary["stopped"] is None
    suites = json.loads((work / "eval" / "report.json").read_text())["suites"]
    assert list(suites) == ["nominal", "camera:3"]
    assert all(s["episodes"] == 1 and 0 <= s["success_rate"] <= 1 for s in suites.values())
    # The progress lines carry elapsed seconds, one per stage.
    for stage in ("demonstrations:", "training:", "final evaluation:"):
        assert any(ln.startswith("[") and " s] " + stage in ln for ln in out.splitlines()), stage
    # bench/first_hour.py's records, in the same TensorFlow-free environment.
    rec_path = tmp_path / "first_hour_full.json"
    rec = subprocess.run(
        [sys.executable, "-m", "bench.first_hour", str(work), "--out", str(rec_path)],
        cwd=ROOT, env=_env(log), capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert rec.returncode == 0, rec.stderr[-3000:]
    recs = json.loads(rec_path.read_text())
    assert [r["suite"] for r in recs] == ["nominal", "camera"]
    assert [r["success_rate"] for r in recs] == [s["success_rate"] for s in suites.values()]
    assert all(r["data_backend"] == "device" and "missing" not in r for r in recs)
    # None of this repository's code asked for TensorFlow in any process of the run. Probes
    # by libraries that go on without it are allowed (etils.epath, under orbax, calls
    # find_spec("tensorflow") once per process to pick its file backend).
    lines = log.read_text().splitlines() if log.exists() else []

    def ours_at(where: str) -> bool:  # the repository's files, not its .venv's libraries
        return (str(ROOT) in where and "site-packages" not in where) or "<string>" in where

    ours = [ln for ln in lines if ours_at(ln.split()[-1])]
    assert not ours, lines
