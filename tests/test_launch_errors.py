"""Every ``launch/`` script answers a user's common mistakes with one ``error:`` line and
exit status 2, never a traceback (the README's promise, ``gam_jax.utils.cli``).

Each script runs in a subprocess as ``__main__``. To pay the interpreter's start-up (JAX,
TensorFlow: seconds each) once per script rather than once per mistake, a small driver
runs one script's cases one after another in the same process (``runpy`` with the case's
``sys.argv``), each delimited on stderr. ``launch/pretrain.py`` and ``launch/evaluate.py``
leave with ``os._exit`` (``hard_exit``), so each of their cases is a process of its own.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch"
ENV = {
    **os.environ,
    "JAX_PLATFORMS": "cpu",
    "COLUMNS": "200",
    "PYTHONUNBUFFERED": "1",
    "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    "GAM_TRACEBACK": "",
}

_DRIVER = textwrap.dedent(
    """
    import json, runpy, sys, traceback
    script, cases = sys.argv[1], json.loads(sys.argv[2])
    for i, argv in enumerate(cases):
        print(f"@@case {i}", file=sys.stderr, flush=True)
        sys.argv = [script, *argv]
        try:
            runpy.run_path(script, run_name="__main__")
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except BaseException:
            traceback.print_exc()  # what the interpreter would print, then exit 1
            code = 1
        sys.stderr.flush()
        print(f"@@rc {code}", file=sys.stderr, flush=True)
    """
)


def _run_cases(script: str, cases: list[list[str]], timeout: int = 300) -> list[tuple[int, str]]:
    """(exit status, stderr) of each argv in ``cases``, run by one interpreter."""
    cmd = [sys.executable, "-c", _DRIVER, str(LAUNCH / script), json.dumps(cases)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=ENV, cwd=ROOT)
    parts = re.split(r"^@@case \d+\n", proc.stderr, flags=re.M)[1:]
    assert len(parts) == len(cases), (script, proc.returncode, proc.stderr[-3000:])
    out = []
    for part in parts:
        body, _, code = part.rpartition("@@rc ")
        out.append((int(code.strip()), body))
    return out


def _run(script: str, *args: str, timeout: int = 300) -> tuple[int, str]:
    cmd = [sys.executable, str(LAUNCH / script), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=ENV, cwd=ROOT)
    return proc.returncode, proc.stderr


def _check(script: str, argv, result: tuple[int, str], *words: str) -> None:
    """Exit 2, no traceback, and an ``error:`` line holding ``words``."""
    code, err = result
    where = f"{script} {' '.join(map(str, argv))}:\n{err[-3000:]}"
    assert "Traceback" not in err, where
    assert code == 2, where
    lines = [ln for ln in err.splitlines() if re.match(r"(\S+: )?error: ", ln)]
    assert len(lines) == 1, where
    for w in words:
        assert str(w) in lines[0], (w, where)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Mistakes on disk: a directory that is no checkpoint, a garbage policy.json, random
    bytes and a cut-short file as model.safetensors, a file where a directory belongs, and
    a gam_sim dataset with a good, a truncated (60 %) and a zeroed (64 bytes) shard."""
    from gam_jax.data.fixtures import sim
    from gam_jax.weights import safetensors_io

    d = tmp_path_factory.mktemp("mistakes")
    (d / "notckpt").mkdir()
    (d / "existing").mkdir()
    (d / "afile").write_text("not a directory\n")
    (d / "garbage").mkdir()
    (d / "garbage" / "policy.json").write_text('{"format": "gam_jax.policy/1", config\n')
    (d / "random").mkdir()
    (d / "random" / "model.safetensors").write_bytes(np.random.default_rng(0).bytes(4096))
    (d / "cut").mkdir()
    st = d / "cut" / "model.safetensors"
    safetensors_io.save({"model.backbone.x": np.ones((1000,), np.float32)}, st)
    st.write_bytes(st.read_bytes()[: st.stat().st_size // 2])
    (d / "empty" / "gam_sim").mkdir(parents=True)
    sim.write(d / "good", "gam_sim", (10, 12, 9, 11), size=32, seed=1)
    for kind in ("truncated", "zeroed"):
        shutil.copytree(d / "good", d / kind)
        (shard,) = (d / kind / "gam_sim" / "1.0.0").glob("*.tfrecord*")
        data = shard.read_bytes()
        if kind == "truncated":
            data = data[: int(0.6 * len(data))]
        else:
            i = len(data) // 2
            data = data[:i] + bytes(64) + data[i + 64 :]
        shard.write_bytes(data)
    return d


def test_export(files, tmp_path):
    d = files
    cases = [
        ([d / "missing", "--format", "torch", "--out", tmp_path / "a"], ["missing"]),
        ([d / "notckpt", "--format", "torch", "--out", tmp_path / "b"], ["notckpt", "policy"]),
        ([d / "notckpt", "--format", "torch", "--out", d / "existing"], ["--overwrite"]),
        ([d / "notckpt", "--format", "da3", "--out", d / "notckpt"], ["would replace"]),
        ([d / "notckpt", "--format", "da3", "--out", d / "notckpt" / "x"], ["inside"]),
        ([d / "garbage", "--format", "torch", "--out", tmp_path / "c"], ["policy.json"]),
    ]
    argvs = [[str(a) for a in argv] for argv, _ in cases]
    for (argv, words), res in zip(cases, _run_cases("export.py", argvs), strict=True):
        _check("export.py", argv, res, *words)
    assert not (d / "notckpt" / "x").exists() and not any(d.glob("notckpt/.x*"))


def test_convert_da3(files, tmp_path):
    d = files
    cases = [
        (["--source", d / "random", "--out", tmp_path / "a.safetensors"], ["implausible"]),
        (["--source", d / "cut" / "model.safetensors", "--out", tmp_path / "b"], ["truncated"]),
        (["--source", d / "missing", "--out", tmp_path / "c"], ["missing"]),
        (["--source", d / "random", "--out", d / "existing"], ["exists", "--overwrite"]),
    ]
    argvs = [[str(a) for a in argv] for argv, _ in cases]
    for (argv, words), res in zip(cases, _run_cases("convert_da3.py", argvs), strict=True):
        _check("convert_da3.py", argv, res, *words)


def test_data_stats(files, tmp_path):
    d, s = files, tmp_path / "stats"
    base = ["--cfg.mixture.datasets", "gam_sim", "--cfg.stats-dir", str(s)]
    on = ["--cfg.mixture.gam-sim-weight", "1"]
    cases = [
        ([*base, *on, "--cfg.data-dir", d / "missing"], ["gam_sim", "no directory"]),
        ([*base, *on, "--cfg.data-dir", d / "empty"], ["gam_sim", "dataset_info.json"]),
        ([*base, "--cfg.data-dir", d / "good"], ["weight 0", "--cfg.mixture.gam-sim-weight"]),
        (
            [*base, *on, "--cfg.data-dir", d / "truncated"],
            ["'gam_sim'", d / "truncated", ".tfrecord-00000", "byte offset", "skip-corrupt"],
        ),
        ([*base, *on, "--cfg.data-dir", d / "zeroed"], ["'gam_sim'", d / "zeroed", "corrupted"]),
    ]
    argvs = [[str(a) for a in argv] for argv, _ in cases]
    for (argv, words), res in zip(cases, _run_cases("data_stats.py", argvs), strict=True):
        _check("data_stats.py", argv, res, *words)


def test_converters_and_labelling(files, tmp_path):
    d = files
    for script, argv, words in [
        ("convert_mimicgen.py", ["--inputs", d / "x.hdf5", "--out", tmp_path, "--name", "m"], []),
        ("convert_mimicgen.py", ["--inputs", d / "afile", "--out", tmp_path, "--name", "m"], []),
        ("convert_robocasa.py", ["--inputs", d / "notckpt", "--out", tmp_path, "--name", "r"], []),
    ]:
        argv = [str(a) for a in argv]
        _check(script, argv, _run_cases(script, [argv])[0], *words, argv[1])
    label = ["--label.model", "da3-small", "--out", str(tmp_path / "l")]
    cases = [
        ([*label, "--label.random-init", "--src", d / "missing" / "1.0.0"], ["missing"]),
        (
            [*label, "--label.checkpoint", d / "random", "--src", d / "good/gam_sim/1.0.0"],
            ["implausible"],
        ),
    ]
    argvs = [[str(a) for a in argv] for argv, _ in cases]
    for (argv, words), res in zip(cases, _run_cases("label_depth.py", argvs), strict=True):
        _check("label_depth.py", argv, res, *words)


def test_evaluate_garbage_policy_json(files, tmp_path):
    argv = [str(files / "garbage"), "--out", str(tmp_path)]
    _check("evaluate.py", argv, _run("evaluate.py", *argv), "garbage/policy.json")


def test_write_configs_bad_flag():
    _check("write_configs.py", ["--bogus"], _run_cases("write_configs.py", [["--bogus"]])[0])


def test_pretrain(files, tmp_path):
    d, w = files, tmp_path / "run"
    common = ["--workdir", str(w), "--data.stats-dir", str(tmp_path / "stats"), "--steps", "1"]
    cases = [
        (["--data.data-dir", d / "empty"], ["gam_sim", "dataset_info.json"]),
        (
            ["--data.data-dir", d / "missing", "--data.mixture.datasets", "bridge_dataset"],
            ["bridge_dataset", "no directory"],
        ),
        (
            ["--data.data-dir", d / "good", "--data.mixture.gam-sim-weight", "0"],
            ["weight 0", "--data.mixture.gam-sim-weight"],
        ),
    ]
    for argv, words in cases:
        argv = [str(a) for a in argv]
        _check("pretrain.py", argv, _run("pretrain.py", *argv, *common), *words)
        assert not w.exists(), f"{argv} left {sorted(w.rglob('*'))}"  # checked before mkdir
    # A corrupt shard met by the run's statistics pass (the loader's own reading of one:
    # tests/data/test_corrupt_shards.py).
    argv = ["--data.data-dir", str(d / "truncated")]
    res = _run("pretrain.py", *argv, *common)
    _check("pretrain.py", argv, res, "'gam_sim'", d / "truncated", "byte offset", "skip-corrupt")
    argv = ["--workdir", str(d / "afile")]
    _check("pretrain.py", argv, _run("pretrain.py", *argv), "afile", "not a directory")
    _check("posttrain.py", argv, _run("posttrain.py", *argv), "afile", "not a directory")


def test_make_demos(files):
    argv = ["--suite", "no_such_task", "--out", str(files / "md")]
    _check("make_demos.py", argv, _run("make_demos.py", *argv), "no_such_task")
    argv = ["--out", str(files / "good"), "--episodes", "1"]  # a complete gam_sim is there
    _check("make_demos.py", argv, _run("make_demos.py", *argv), "--overwrite")
