"""The notebooks in notebooks/: stored clean, and every code cell runs.

Each notebook runs in a fresh process, its code cells in order in one namespace, with
``GAM_NOTEBOOK_SIZE=small`` (the notebooks' settings cell reads it) and its files in a
temporary ``GAM_NOTEBOOK_WORKDIR``. A process of its own because MJX-Warp (used by
``quickstart`` and ``train_and_evaluate``) can hang the interpreter at exit: the runner
below leaves with ``os._exit``, as the simulator's scripts do. XLA compiles at LLVM
optimisation level 0 there: the notebooks' small models are compile-bound on a CPU (the
quickstart took 60 s of CPU instead of 98 s), and their numbers do not depend on it.

    python tests/test_notebooks.py notebooks/quickstart.ipynb   # one notebook, as the test runs it
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
# A dozen training steps plus two 160-step MJX-Warp episodes: minutes on a 2-core CPU.
SLOW = {"train_and_evaluate.ipynb"}
TIMEOUT = 900  # seconds per notebook
DONE = "[notebook] all cells ran"


def code_cells(path: Path) -> list[tuple[int, str]]:
    """(cell index, source) of every code cell of the notebook at ``path``."""
    cells = json.loads(path.read_text())["cells"]
    return [(i, "".join(c["source"])) for i, c in enumerate(cells) if c["cell_type"] == "code"]


def run_cells(path: Path) -> None:
    """Runs the code cells of ``path`` in order in one namespace, timing each."""
    namespace: dict = {"__name__": "__notebook__"}
    t_all = time.perf_counter()
    for i, source in code_cells(path):
        t = time.perf_counter()
        exec(compile(source, f"{path.name}[cell {i}]", "exec"), namespace)  # noqa: S102
        print(f"[notebook] cell {i}: {time.perf_counter() - t:.1f} s", flush=True)
    print(f"{DONE} in {time.perf_counter() - t_all:.1f} s", flush=True)


def _params():
    return [
        pytest.param(p, id=p.name, marks=[pytest.mark.slow] if p.name in SLOW else [])
        for p in NOTEBOOKS
    ]


def test_there_is_a_notebook():
    assert {"quickstart.ipynb", "data.ipynb", "train_and_evaluate.ipynb"} <= {
        p.name for p in NOTEBOOKS
    }


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_stored_clean(path):
    """nbformat 4.5 JSON, unique cell ids, no outputs or execution counts, a settings cell."""
    nb = json.loads(path.read_text())
    assert (nb["nbformat"], nb["nbformat_minor"]) >= (4, 5), path.name
    assert nb["metadata"]["kernelspec"]["language"] == "python"
    ids = [c.get("id") for c in nb["cells"]]
    assert all(ids) and len(set(ids)) == len(ids), f"{path.name}: missing or repeated cell ids"
    for i, c in enumerate(nb["cells"]):
        assert c["cell_type"] in ("markdown", "code"), (path.name, i)
        assert isinstance(c["source"], list) and all(isinstance(s, str) for s in c["source"])
        if c["cell_type"] == "code":
            assert c["outputs"] == [] and c["execution_count"] is None, (
                f"{path.name} cell {i} has outputs: clear them before committing"
            )
    kinds = [c["cell_type"] for c in nb["cells"]]
    assert kinds[0] == "markdown" and kinds.count("markdown") >= kinds.count("code") // 2
    first_code = code_cells(path)[0][1]
    assert "GAM_NOTEBOOK_SIZE" in first_code and "GAM_NOTEBOOK_WORKDIR" in first_code


@pytest.mark.parametrize("path", _params())
def test_notebook_runs(path, tmp_path):
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    env = {
        **os.environ,
        "XLA_FLAGS": flags.strip(),
        "GAM_NOTEBOOK_SIZE": "small",
        "GAM_NOTEBOOK_WORKDIR": str(tmp_path),
        "JAX_PLATFORMS": "cpu",
        "PYTHONUNBUFFERED": "1",
    }
    env.pop("GAM_CHECKPOINT", None)
    proc = subprocess.run(
        [sys.executable, __file__, str(path)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        cwd=tmp_path,  # nothing a notebook writes lands in the repository
        env=env,
    )
    if proc.returncode != 0 or DONE not in proc.stdout:
        tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-60:])
        pytest.fail(f"{path.name} failed (exit {proc.returncode}):\n{tail}")
    print(proc.stdout[-2000:])


if __name__ == "__main__":
    code = 0
    try:
        run_cells(Path(sys.argv[1]).resolve())
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # MJX-Warp can hang the interpreter at exit
