"""Two processes on this machine (local coordinator, gloo CPU collectives, 4 fake devices
each) train 3 steps and give the losses of one process with 8 devices."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import pytest

from tests.train.conftest import ROOT, TIMEOUT, run_worker, worker_env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(workdir, opts) -> tuple[list[dict] | None, str]:
    """Runs the worker as 2 processes; (their RESULT records, or None and the failed log)."""
    port = _free_port()
    procs = []
    for pid in range(2):
        env = worker_env(
            4, GAM_COORDINATOR=f"127.0.0.1:{port}", GAM_NUM_PROCESSES="2", GAM_PROCESS_ID=str(pid)
        )
        cmd = [
            sys.executable,
            "-m",
            "tests.train._worker",
            "multiprocess",
            str(workdir),
            json.dumps(opts),
        ]
        procs.append(
            subprocess.Popen(
                cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
            )
        )
    outs, failed = [], ""
    for p in procs:
        out, _ = p.communicate(timeout=TIMEOUT)
        lines = [ln for ln in out.splitlines() if ln.startswith("RESULT ")]
        if not lines:
            failed += f"process failed (exit {p.returncode}):\n" + "\n".join(out.splitlines()[-30:])
        else:
            outs.append(json.loads(lines[0][7:]))
    return (None if failed else outs), failed


def test_two_processes_match_one_process_with_8_devices(tmp_path, t5_dir):
    opts = {"t5": t5_dir}
    one = run_worker("multiprocess", tmp_path / "one", opts, devices=8)
    outs, failed = _two_processes(tmp_path / "two", opts)
    if outs is None and "coordination service" in failed:
        # The local JAX coordinator's RPCs can time out on a 2-core host under load (seen
        # once in 4 suite runs, 2026-12-21: "Failed to send RPC to coordination service");
        # that is the test machine, not the trainer: one more try, in a fresh directory.
        outs, failed = _two_processes(tmp_path / "two_again", opts)
    assert outs is not None, failed
    assert [o["process_count"] for o in outs] == [2, 2]
    assert sorted(o["process_index"] for o in outs) == [0, 1]
    assert one["devices"] == 8 and outs[0]["devices"] == 8  # global devices
    for o in outs:
        assert o["losses"] == pytest.approx(one["losses"], rel=1e-5)
