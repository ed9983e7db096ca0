"""bench/warp_aot: a CPU launch of a Warp kernel leaves its module built for sm_90 in the
kernel cache, under the name a GPU's Warp looks for (both output formats), at the block
size the CUDA launch would use."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("warp")
ROOT = Path(__file__).resolve().parents[2]

PROGRAM = textwrap.dedent(
    """
    import warp as wp
    wp.config.log_level = wp.LOG_WARNING
    wp.init()

    @wp.kernel
    def twice(a: wp.array(dtype=float)):
        i = wp.tid()
        a[i] = a[i] * 2.0

    a = wp.array([1.0, 2.0], dtype=float, device="cpu")
    wp.launch(twice, dim=2, inputs=[a], device="cpu")
    wp.launch(twice, dim=2, inputs=[a], device="cpu", block_dim=64)
    m = twice.module
    print(m.get_module_identifier(256), m.get_module_identifier(64), a.numpy().tolist())
    """
)


def test_cpu_launch_builds_the_gpu_module(tmp_path):
    env = dict(os.environ)
    env.update(
        PYTHONPATH=f"{ROOT / 'bench' / 'warp_aot'}{os.pathsep}{env.get('PYTHONPATH', '')}",
        WARP_AOT_ARCH="90",
        WARP_AOT_LOG=str(tmp_path / "aot.log"),
        WARP_CACHE_PATH=str(tmp_path / "cache"),
    )
    script = tmp_path / "prog.py"
    script.write_text(PROGRAM)
    r = subprocess.run(
        [sys.executable, str(script)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    id256, id64, values = r.stdout.split(maxsplit=2)
    assert values.strip() == "[4.0, 8.0]"  # the hook leaves the launches themselves alone
    assert id256 != id64  # the block size is part of the module's identity
    (root,) = (tmp_path / "cache").iterdir()  # Warp's version folder
    for ident in (id256, id64):
        for ext in ("sm90.cubin", "sm90.ptx", "meta"):
            f = root / ident / f"{ident}.{ext}"
            assert f.is_file() and f.stat().st_size > 0, f
    log = (tmp_path / "aot.log").read_text().splitlines()
    assert len(log) == 4 and all("\tcompiled\t" in line for line in log), log
