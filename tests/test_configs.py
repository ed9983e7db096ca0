"""configs/*.json are in sync with the presets and load back into equal dataclasses."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gam_jax.utils.config import load_json

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "launch"))
import write_configs  # noqa: E402


def test_configs_folder_matches_the_code():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "launch/write_configs.py"), "--check"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("rel", sorted(write_configs.presets()))
def test_each_file_loads_back(rel):
    cfg = write_configs.presets()[rel]
    assert load_json(type(cfg), ROOT / "configs" / rel) == cfg


def test_check_fails_on_a_stale_file(tmp_path):
    assert write_configs.main(["--out", str(tmp_path)]) == 0
    path = tmp_path / "model" / "gam-small.json"
    data = json.loads(path.read_text())
    data["chunk"] += 1
    path.write_text(json.dumps(data))
    assert write_configs.main(["--check", "--out", str(tmp_path)]) == 1
