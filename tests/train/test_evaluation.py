"""Periodic MJX evaluation during training (gam_jax.train.evaluation).

The fast tests check the settings and the scalars without simulating; the slow one trains
the tiny model with ``eval.every=2`` in a subprocess (MJX-Warp can hang the interpreter at
exit) and reads the success rates back from the TensorBoard events.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from gam_jax.sim import evaluator as sim_eval
from gam_jax.sim import tasks
from gam_jax.train import config as C
from gam_jax.train import evaluation
from tests.train import tiny
from tests.train.conftest import ROOT, worker_env

EVAL_TIMEOUT = 2400  # seconds: ~3 min on 2 quiet cores, 18 min measured under load 15


def tb_scalars(directory) -> dict[str, dict[int, float]]:
    """``{tag: {step: value}}`` of the TensorBoard event files in ``directory``."""
    from tensorboardX.proto import event_pb2

    out: dict[str, dict[int, float]] = {}
    for path in sorted(directory.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i + 12 <= len(data):  # TFRecord: u64 length, u32 crc, payload, u32 crc
            (n,) = struct.unpack("<Q", data[i : i + 8])
            event = event_pb2.Event.FromString(data[i + 12 : i + 12 + n])
            i += 12 + n + 4
            for v in event.summary.value:
                if v.HasField("simple_value"):
                    out.setdefault(v.tag, {})[event.step] = v.simple_value
    return out


def eval_config(tmp_path, **kw):
    return tiny.train_config(tmp_path, eval=C.EvalConfig(every=2, **kw))


def test_sim_config_follows_the_run():
    cfg = eval_config("/tmp/x", suite="lift_can,open_drawer", episodes=3).replace(seed=7)
    s = evaluation.sim_config(cfg)
    assert (s.suite, s.episodes, s.chunk, s.seed) == ("lift_can,open_drawer", 3, 4, 7)
    assert s.perturb == () and s.video_envs == 0  # nominal scenes only
    assert evaluation.policy_model_config(cfg).backbone.param_dtype == "float32"


def test_evaluator_is_lazy_and_sized_by_the_plan(tmp_path):
    ev = evaluation.PeriodicEval(
        eval_config(tmp_path, suite="lift_can", episodes=3, num_envs=20), {}, language=object()
    )
    assert ev._env is None  # nothing simulated or compiled before the first evaluation
    assert ev.num_envs == 3  # never more worlds than episodes
    ev = evaluation.PeriodicEval(
        eval_config(tmp_path, suite="all", episodes=10, num_envs=64), {}, language=object()
    )
    assert ev.num_envs == 50  # 100 episodes on at most 64 worlds: 2 batches of 50


def test_bad_suite_fails_at_construction(tmp_path):
    with pytest.raises(ValueError, match="lift_cup"):
        evaluation.PeriodicEval(eval_config(tmp_path, suite="lift_cup"), {}, language=object())


def test_language_model_needs_the_encoder(tmp_path):
    with pytest.raises(ValueError, match="language"):
        evaluation.PeriodicEval(eval_config(tmp_path, suite="lift_can"), {}, language=None)


def test_scalars_per_task_and_mean():
    ids = tasks.task_ids(["lift_can", "lift_can", "open_drawer", "open_drawer"])
    results = {
        "task": ids,
        "axis": np.full(4, -1, np.int32),
        "level": np.zeros(4, np.int32),
        "success": np.array([True, False, True, True]),
        "length": np.array([50, 160, 80, 90], np.int32),
        "failed": np.zeros(4, bool),
    }
    out = evaluation.scalars(sim_eval.summarize(results))
    assert out == {
        "eval/success/lift_can": 0.5,
        "eval/success/open_drawer": 1.0,
        "eval/success_mean": 0.75,
    }


@pytest.mark.slow
@pytest.mark.timeout(EVAL_TIMEOUT + 120)
def test_training_logs_success_rates(tmp_path):
    """4 steps of the tiny model, eval every 2 (1 lift_can episode): the success keys are
    logged at steps 2 and 4, from one environment built once."""
    work = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "tests.train._eval_worker", str(work)],
        capture_output=True,
        text=True,
        timeout=EVAL_TIMEOUT,
        cwd=ROOT,
        env=worker_env(devices=2),
    )
    tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-40:])
    assert proc.returncode == 0, tail
    info = json.loads((work / "worker.json").read_text())
    assert info["step"] == 4 and info["env_builds"] == 1, info
    tb = tb_scalars(work / "tb")
    assert sorted(tb["loss"]) == [1, 2, 3, 4]
    rate = tb["eval/success/lift_can"]
    assert sorted(rate) == [2, 4]  # every 2 steps, nothing in between
    assert all(v in (0.0, 1.0) for v in rate.values())  # one episode each
    assert tb["eval/success_mean"] == rate
    assert all(v > 0 for v in tb["eval/seconds"].values())
    assert not [k for k in tb if k.startswith("eval/success/") and k != "eval/success/lift_can"]
    print(f"eval worker: {info['seconds']:.0f} s, eval seconds {tb['eval/seconds']}")
