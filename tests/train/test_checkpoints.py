"""Checkpoints: exact resume (data iterator included) with the whole run's loss history, a
corrupt newest checkpoint skipped with one readable warning, a policy directory lost to a
kill written again, SIGTERM leaves a restorable checkpoint, restore onto another mesh."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.fixtures import sim as sim_fixture
from gam_jax.train import config as C
from gam_jax.train import train
from tests.train import tiny
from tests.train.conftest import ROOT, run_worker, worker_env


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory):
    """A gam_sim-layout RLDS dataset of 4 short episodes (32 px, depth)."""
    root = tmp_path_factory.mktemp("train_data")
    sim_fixture.write(root, "gam_sim", (14, 12, 16, 13), size=32)
    return root


def rlds_config(workdir, data_root, stats_dir, t5, **kw) -> C.TrainConfig:
    data = DataConfig(
        mixture=MixtureConfig(datasets=("gam_sim",), gam_sim_weight=1.0),
        data_dir=str(data_root),
        stats_dir=str(stats_dir),
        shuffle_buffer=16,
        episode_buffer=2,
        interleave=2,
        parallel=1,
        deterministic=True,
        resume="exact",
    )
    return tiny.train_config(workdir, source="rlds", data=data, t5=t5, **kw)


def test_stop_resume_continue_equals_uninterrupted(tmp_path, sim_data, t5_dir):
    stats = tmp_path / "stats"
    full = train(rlds_config(tmp_path / "full", sim_data, stats, t5_dir, steps=4))
    cfg = rlds_config(tmp_path / "split", sim_data, stats, t5_dir, steps=4)
    first = train(cfg, stop_after=2)
    assert first["stopped"] == "stop_after" and first["step"] == 2
    second = train(cfg)
    assert second["start_step"] == 2 and second["trained_steps"] == 2
    # The whole run's losses (steps 1-2 kept in checkpoint 2), bit-identical to one call's.
    assert first["losses"] == full["losses"][:2]
    assert second["losses"] == full["losses"] and second["loss_steps"] == [1, 2, 3, 4]


def tensorboard_scalars(tb_dir, tag: str) -> list[tuple[int, float]]:
    """(step, value) of ``tag`` as TensorBoard shows them: event files in the order they
    were written, a SessionLog START at step s dropping the earlier files' events at or
    after s (TensorBoard's handling of a restarted run)."""
    import struct

    from tensorboardX.proto import event_pb2

    def events(path):
        data, i = path.read_bytes(), 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i : i + 8])
            ev = event_pb2.Event()
            ev.ParseFromString(data[i + 12 : i + 12 + n])
            yield ev
            i += 12 + n + 4

    files = sorted(tb_dir.glob("events.out.tfevents.*"), key=lambda f: next(events(f)).wall_time)
    out: list[tuple[int, float]] = []
    for f in files:
        for ev in events(f):
            if ev.HasField("session_log") and ev.session_log.status == ev.session_log.START:
                out = [(s, v) for s, v in out if s < ev.step]
            for v in ev.summary.value:
                if v.tag == tag:
                    out.append((ev.step, v.simple_value))
    return out


def test_truncated_newest_checkpoint_is_skipped(tmp_path, t5_dir):
    """A run of 4 steps, its newest checkpoint (4) cut short, a rerun to 5: it resumes from
    2 with one readable warning on the console, redoes steps 3-4 once in TensorBoard and
    reports the whole run's losses; the console shows the resume and a line per step."""
    opts = {"t5": t5_dir, "log": {"every": 1, "progress": False, "tensorboard": True}}
    cmd = [sys.executable, "-m", "tests.train._worker", "truncated_resume", str(tmp_path)]
    proc = subprocess.run(
        [*cmd, json.dumps(opts)],
        cwd=ROOT,
        env=worker_env(1),
        capture_output=True,
        text=True,
        timeout=900,
    )
    result = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert result, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = json.loads(result[0][7:])
    first, second = out["first"], out["second"]
    assert second["start_step"] == 2 and second["step"] == 5 and second["trained_steps"] == 3
    assert second["loss_steps"] == [1, 2, 3, 4, 5]
    assert second["losses"][:2] == first["losses"][:2]  # steps 1-2 from the checkpoint's meta
    console = proc.stdout + proc.stderr
    rerun = console.split("=== rerun", 1)[1]
    warned = [ln for ln in rerun.splitlines() if "does not restore" in ln]
    assert len(warned) == 1, rerun[-3000:]
    assert str(tmp_path / "checkpoints" / "4") in warned[0]
    assert "Error reading" in warned[0] and "pybind11" not in warned[0], warned[0]
    for noise in ("Traceback", "never retrieved", "Event loop is closed", "bound method"):
        assert noise not in console, console[max(0, console.find(noise) - 1500) :][:4000]
    assert f"resumed from {tmp_path / 'checkpoints' / '2'} (step 2 of 5)" in rerun
    early = "the train step compiled beside the data's start-up in" in console
    assert early or "compiling the train step..." in console
    assert "compiled (and ran step 1) in" in console
    for step in range(1, 5):
        assert f"step {step}/4 loss=" in console
    assert "step 5/5 loss=" in rerun
    aside = tmp_path / "checkpoints" / "unrestorable"
    assert [p.name.split(".")[0] for p in aside.iterdir()] == ["4"]
    assert (tmp_path / "checkpoints" / "4").is_dir()  # written again by the resumed run
    shown = tensorboard_scalars(tmp_path / "tb", "loss")
    assert [s for s, _ in shown] == [1, 2, 3, 4, 5]
    assert [v for _, v in shown] == pytest.approx(second["losses"], rel=1e-6)
    # The input wait is part of each logged window's wall time (one window per step here).
    waits = dict(tensorboard_scalars(tmp_path / "tb", "data_wait_ms"))
    steps_ms = dict(tensorboard_scalars(tmp_path / "tb", "step_ms"))
    assert sorted(waits) == [1, 2, 3, 4, 5]
    assert all(0 <= waits[s] <= steps_ms[s] + 1e-3 for s in waits), (waits, steps_ms)


def test_set_aside_checkpoints_are_pruned_to_the_newest(tmp_path):
    from gam_jax.train.checkpoints import KEEP_UNRESTORABLE, prune_unrestorable

    for i, name in enumerate(["4.100", "6.300", "4.200", "8.50"]):
        (tmp_path / name).mkdir()
        (tmp_path / name / "f").write_text(str(i))
    gone = prune_unrestorable(tmp_path, 2)
    assert sorted(p.name for p in gone) == ["4.100", "8.50"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["4.200", "6.300"]
    assert KEEP_UNRESTORABLE >= 1


def test_restore_error_is_one_readable_line():
    from gam_jax.train.checkpoints import restore_error

    spec = "<bound method pybind11_detail_function_record_v1.spec of TensorStore({\n 'a': 1})>"
    try:
        try:
            raise ValueError('OUT_OF_RANGE: Error reading "params.w/0.0" in OCDBT database')
        except ValueError as inner:
            raise Exception(
                f"Encountered error while reading array index: (0,). See full TensorStore "
                f"details: {spec}"
            ) from inner
    except Exception as e:  # noqa: BLE001
        text = restore_error(e)
    assert text == 'ValueError: OUT_OF_RANGE: Error reading "params.w/0.0" in OCDBT database'


def test_abandoned_orbax_reads_are_not_reported_after_a_failed_restore():
    """asyncio's "Task exception was never retrieved" for a read that orbax abandoned (its
    code under .../orbax/...) is dropped once a restore failed; other tasks' still show."""
    import asyncio
    import gc
    import logging
    import os
    import traceback

    from gam_jax.train import checkpoints as ckpt_lib

    def task_failing_in(filename: str):
        ns: dict = {}
        exec(
            compile("async def read():\n    raise ValueError('cut short')\n", filename, "exec"), ns
        )
        loop = asyncio.new_event_loop()
        task = loop.create_task(ns["read"]())
        loop.run_until_complete(asyncio.sleep(0))
        loop.close()
        return task

    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    logger = logging.getLogger("asyncio")
    logger.addHandler(handler)

    def bare_future_failing(text):  # TensorStore's errors: set on a future, no frames
        loop = asyncio.new_event_loop()
        fut = loop.create_future()
        fut.set_exception(ValueError(text))
        loop.close()
        return fut

    try:
        ckpt_lib._quiet_abandoned_reads(os.path.join(os.sep, "ckpt", "4"))
        orbax_file = os.path.join(os.sep, "site-packages", "orbax", "checkpoint", "x.py")
        for name in (orbax_file, "/elsewhere/mine.py"):
            task = task_failing_in(name)
            del task
            gc.collect()
        for d in ("4", "40"):  # the restored checkpoint's read errors only, not 40's
            fut = bare_future_failing(f'Error reading "x" at local file "/ckpt/{d}/state/"')
            del fut
            gc.collect()
    finally:
        logger.removeHandler(handler)
    shown = [r for r in records if "never retrieved" in r.getMessage()]
    assert len(shown) == 2
    assert "mine.py" in "".join(traceback.format_exception(*shown[0].exc_info))
    assert "/ckpt/40/state/" in str(shown[1].exc_info[1])


def test_abandoned_reads_finishing_on_a_closed_loop_are_not_reported():
    """TensorStore's threads report a failed restore's late reads as unraisable errors
    ("Event loop is closed"); after a failed restore those are dropped, others still go to
    the previous hook."""
    import asyncio
    import sys

    from gam_jax.train import checkpoints as ckpt_lib

    loop = asyncio.new_event_loop()
    loop.close()

    class LateRead:  # raises in __del__: Python reports it as unraisable
        def __init__(self, closed: bool):
            self.closed = closed

        def __del__(self):
            if self.closed:
                loop.call_soon_threadsafe(print)  # RuntimeError: Event loop is closed
            raise ValueError("mine")

    seen = []
    saved = sys.unraisablehook
    sys.unraisablehook = lambda u: seen.append(repr(u.exc_value))
    try:
        ckpt_lib._quiet_abandoned_reads(os.path.join(os.sep, "ckpt", "4"))
        LateRead(True)
        LateRead(False)
    finally:
        sys.unraisablehook = saved
    assert seen == ["ValueError('mine')"]


def test_rerun_writes_a_policy_directory_lost_to_a_kill(tmp_path, t5_dir):
    """Killed after checkpoint 2 committed but before policy_2 was renamed into place: the
    rerun writes policy_2 (the same params) and removes the temporary it left."""
    from gam_jax.policy.checkpoint import PARAMS_FILE
    from gam_jax.weights import params_io

    cfg = tiny.train_config(tmp_path, steps=2, t5=t5_dir)
    first = train(cfg)
    policy = tmp_path / "policy_2"
    assert first["policy"] == str(policy)
    want, _ = params_io.load_params(policy / PARAMS_FILE)
    shutil.rmtree(policy)
    tmp = tmp_path / ".policy_2.x1y2z3"
    tmp.mkdir()
    (tmp / PARAMS_FILE).write_bytes(b"half written")
    out = train(cfg)
    assert out["start_step"] == 2 and out["trained_steps"] == 0
    assert out["policy"] == str(policy) and (policy / "policy.json").is_file()
    got, _ = params_io.load_params(policy / PARAMS_FILE)
    flat_w, flat_g = params_io.flatten(want), params_io.flatten(got)
    assert flat_w.keys() == flat_g.keys()
    assert all(np.array_equal(flat_w[k], flat_g[k]) for k in flat_w)
    assert not list(tmp_path.glob(".policy_*"))
    assert out["loss_steps"] == [1, 2] and out["losses"] == first["losses"]


def test_rerun_writes_every_kept_checkpoints_lost_policy(tmp_path, t5_dir):
    """Kept checkpoints 2 and 4, both policy directories lost: the rerun writes both, each
    with the params of its own checkpoint (policy_2 differs from policy_4)."""
    from gam_jax.policy.checkpoint import PARAMS_FILE
    from gam_jax.weights import params_io

    cfg = tiny.train_config(tmp_path, steps=4, t5=t5_dir)
    train(cfg)
    want = {s: params_io.flatten(params_io.load_params(tmp_path / f"policy_{s}" / PARAMS_FILE)[0])
            for s in (2, 4)}  # fmt: skip
    assert any(not np.array_equal(want[2][k], want[4][k]) for k in want[2])
    for s in (2, 4):
        shutil.rmtree(tmp_path / f"policy_{s}")
    out = train(cfg)
    assert out["start_step"] == 4 and out["trained_steps"] == 0
    for s in (2, 4):
        got = params_io.flatten(params_io.load_params(tmp_path / f"policy_{s}" / PARAMS_FILE)[0])
        assert got.keys() == want[s].keys()
        assert all(np.array_equal(want[s][k], got[k]) for k in got), s


def test_sigterm_saves_a_restorable_checkpoint(tmp_path, t5_dir):
    opts = {"steps": 10_000, "t5": t5_dir, "checkpoint": {"every": 10_000, "async_save": True}}
    cmd = [sys.executable, "-m", "tests.train._worker", "train", str(tmp_path), json.dumps(opts)]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=worker_env(1),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.time() + 600
    while not (tmp_path / "config.json").exists():  # written once SIGTERM is handled
        assert proc.poll() is None and time.time() < deadline, proc.stdout.read()[-3000:]
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=600)
    result = json.loads(next(ln for ln in out.splitlines() if ln.startswith("RESULT "))[7:])
    assert result["stopped"] == "SIGTERM"
    stopped_at = result["step"]
    assert (tmp_path / "checkpoints" / str(stopped_at)).is_dir()
    assert (tmp_path / f"policy_{stopped_at}" / "params.safetensors").is_file()
    resumed = train(tiny.train_config(tmp_path, steps=stopped_at + 1, t5=t5_dir))
    assert resumed["start_step"] == stopped_at and resumed["step"] == stopped_at + 1


def test_restore_onto_a_different_mesh(tmp_path):
    out = run_worker("restore_mesh", tmp_path)
    assert out["second_start"] == 2 and out["second_history"] == out["first"]
    assert out["first"] == pytest.approx(out["ref"][:2], rel=1e-6)
    assert out["second"] == pytest.approx(out["ref"][2:], rel=1e-5)


def test_time_limit_ends_training_as_its_last_step_would(tmp_path, t5_dir):
    """A time limit already spent when training starts: the run ends after its first step
    (log every step) with checkpoint 1 and policy_1, not as a stop (the final evaluation
    runs after it); the same run without the limit resumes there and trains to the end."""
    cfg = tiny.train_config(tmp_path, steps=4, t5=t5_dir, time_limit_s=5.0)
    out = train(cfg, started=time.time() - 60)
    assert out["step"] == 1 and out["time_limited"] and out["stopped"] is None
    assert (tmp_path / "checkpoints" / "1").is_dir()
    assert (tmp_path / "policy_1" / "params.safetensors").is_file()
    rest = train(cfg.replace(time_limit_s=None))
    assert rest["start_step"] == 1 and rest["step"] == 4 and not rest["time_limited"]


def test_time_limit_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match=r"TrainConfig\.time_limit_s: must be > 0"):
        tiny.train_config(tmp_path, time_limit_s=0.0)
