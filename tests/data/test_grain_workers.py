"""Grain worker processes: samples sent in groups (same stream, exact resume mid-group), and
a SIGTERM to the process group that leaves the workers serving batches."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from gam_jax.data import grain_pipeline
from gam_jax.data.augment import AugmentConfig
from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.grain_loader import GrainLoader, group_size
from gam_jax.data.window import WindowConfig

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def cfg(ar_root):
    return DataConfig(
        mixture=MixtureConfig(datasets=("mimicgen_fix", "robocasa365_fix")),
        data_dir=str(ar_root),
        backend="grain",
        augment=AugmentConfig(image_size=16),
        window=WindowConfig(H=2, C=3),
        batch_size=4,
        parallel=2,
        seed=11,
    )


def _loader(cfg):
    return GrainLoader(grain_pipeline.build(cfg, process_index=0, process_count=1))


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_groups_hold_the_samples_in_order(cfg):
    ds = grain_pipeline.build(cfg, process_index=0, process_count=1).dataset
    groups = grain_pipeline.grouped(ds, 3)
    flat = [s for k in range(4) for s in grain_pipeline.unstack_samples(groups[k])]
    assert len(flat) == 12
    for i, s in enumerate(flat):
        want = ds[i]
        assert s.keys() == want.keys()
        for k, v in want.items():
            assert type(s[k]) is type(v) or isinstance(v, np.ndarray), k  # bytes stay bytes
            np.testing.assert_array_equal(s[k], v, err_msg=k)
    # A finite stream ends with a shorter group.
    finite = grain_pipeline.build(
        dataclasses.replace(cfg, train=False), process_index=0, process_count=1
    ).dataset
    last = grain_pipeline.grouped(finite, 7)
    assert len(last) == -(-len(finite) // 7)
    assert len(grain_pipeline.unstack_samples(last[len(last) - 1])) == len(finite) - 7 * (
        len(last) - 1
    )
    assert group_size(cfg) == 1 and group_size(dataclasses.replace(cfg, grain_workers=2)) == 16


def test_worker_groups_resume_mid_group(cfg, tmp_path):
    # 3 samples a group, 4 a batch: after 2 batches the loader is 2 samples into group 2.
    workers = dataclasses.replace(cfg, grain_workers=2, grain_group=3)
    a = _loader(workers)
    for _ in range(2):
        next(a)
    assert a._taken == 2 and len(a._pending) == 1
    a.save(tmp_path / "w")
    want = [next(a) for _ in range(3)]
    a.close()
    assert json.loads((tmp_path / "w" / "loader.json").read_text())["group_offset"] == 2
    b = _loader(workers)
    b.restore(tmp_path / "w")
    for w in want:
        _same(next(b), w)
    b.close()
    threads = _loader(cfg)  # in-process, one sample an element: the same stream
    ref = [next(threads) for _ in range(5)]
    for w, r in zip(want, ref[2:], strict=True):
        _same(w, r)
    other = _loader(dataclasses.replace(workers, grain_group=4))
    with pytest.raises(ValueError, match="samples per Grain element"):
        other.restore(tmp_path / "w")
    other.close()


SIGTERM_SCRIPT = textwrap.dedent(
    """
    import json, multiprocessing, os, signal, sys
    from gam_jax.data import grain_pipeline
    from gam_jax.data.augment import AugmentConfig
    from gam_jax.data.config import DataConfig, MixtureConfig
    from gam_jax.data.grain_loader import GrainLoader
    from gam_jax.data.window import WindowConfig

    if __name__ == "__main__":
        cfg = DataConfig(
            mixture=MixtureConfig(datasets=("mimicgen_fix",)), data_dir=sys.argv[1],
            backend="grain", augment=AugmentConfig(image_size=16), window=WindowConfig(H=2, C=3),
            batch_size=4, parallel=1, grain_workers=2, grain_group=2,
        )
        got = []
        signal.signal(signal.SIGTERM, lambda *a: got.append("SIGTERM"))
        loader = GrainLoader(grain_pipeline.build(cfg, process_index=0, process_count=1))
        next(loader)  # groups 0 and 1: both workers have started (and run their init)
        pids = [p.pid for p in multiprocessing.active_children()]
        os.killpg(os.getpgrp(), signal.SIGTERM)  # as `timeout -s TERM` does
        n = sum(len(next(loader)["images"]) for _ in range(8))  # more than is buffered
        print("RESULT " + json.dumps({"got": got, "samples": n, "workers": pids}), flush=True)
        if sys.argv[2] == "kill":  # the workers must not outlive a killed parent
            os.kill(os.getpid(), signal.SIGKILL)
        loader.close()
    """
)


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")  # a zombie has exited; only its reaping is pending


def _run(ar_root, tmp_path, mode: str):
    script = tmp_path / "sigterm.py"
    script.write_text(SIGTERM_SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # Output to files, not pipes: a worker that outlived its parent would hold a pipe open.
    with open(tmp_path / "out.txt", "w") as out, open(tmp_path / "err.txt", "w") as err:
        proc = subprocess.run(
            [sys.executable, str(script), str(ar_root), mode],
            cwd=tmp_path, env=env, stdout=out, stderr=err, timeout=300,
            start_new_session=True,  # its own process group, which it signals
        )  # fmt: skip
    proc.stderr = (tmp_path / "err.txt").read_text()
    lines = [
        ln for ln in (tmp_path / "out.txt").read_text().splitlines() if ln.startswith("RESULT ")
    ]
    assert lines, (proc.returncode, proc.stderr[-3000:])
    return proc, json.loads(lines[0][7:])


def test_workers_outlive_a_sigterm_to_the_group(ar_root, tmp_path):
    proc, out = _run(ar_root, tmp_path, "close")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert out["got"] == ["SIGTERM"] and out["samples"] == 32 and len(out["workers"]) == 2


def test_workers_exit_with_a_killed_parent(ar_root, tmp_path):
    proc, out = _run(ar_root, tmp_path, "kill")
    assert proc.returncode == -signal.SIGKILL
    deadline = time.time() + 20
    try:
        while not all(_gone(p) for p in out["workers"]) and time.time() < deadline:
            time.sleep(0.2)
        assert all(_gone(p) for p in out["workers"]), out["workers"]
    finally:  # this test's own processes: none is left behind if it fails
        for p in out["workers"]:
            if not _gone(p):
                os.kill(p, signal.SIGKILL)
