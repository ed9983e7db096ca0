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


def test_two_processes_match_one_process_with_8_devices(tmp_path, t5_dir):
    opts = {"t5": t5_dir}
    one = run_worker("multiprocess", tmp_path / "one", opts, devices=8)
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
            str(tmp_path / "two"),
            json.dumps(opts),
        ]
        procs.append(
            subprocess.Popen(
                cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
            )
        )
    outs = []
    for p in procs:
        out, _ = p.communicate(timeout=TIMEOUT)
        lines = [ln for ln in out.splitlines() if ln.startswith("RESULT ")]
        assert lines, f"process failed (exit {p.returncode}):\n" + "\n".join(out.splitlines()[-30:])
        outs.append(json.loads(lines[0][7:]))
    assert [o["process_count"] for o in outs] == [2, 2]
    assert sorted(o["process_index"] for o in outs) == [0, 1]
    assert one["devices"] == 8 and outs[0]["devices"] == 8  # global devices
    for o in outs:
        assert o["losses"] == pytest.approx(one["losses"], rel=1e-5)
