"""The command lines: tyro flags -> a converted / labelled dataset and its summary file."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import tyro

from gam_jax.data.converters import fixtures

LAUNCH = Path(__file__).resolve().parents[3] / "launch"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"launch_{name}", LAUNCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve string annotations through it
    spec.loader.exec_module(mod)
    return mod


def test_convert_mimicgen_cli(tmp_path, rlds_reader):
    fixtures.write_robomimic_hdf5(tmp_path / "stack_d1.hdf5", n_demos=2, T=4, image_size=16)
    mod = _load("convert_mimicgen")
    args = tyro.cli(
        mod.Args,
        args=[
            "--inputs", str(tmp_path),
            "--out", str(tmp_path / "rlds"),
            "--name", "mg",
            "--convert.image-size", "28",
            "--convert.language", "stack the cubes",
        ],
    )  # fmt: skip
    s = mod.main(args)
    assert s["splits"]["train"]["episodes"] == 2
    saved = json.loads((tmp_path / "rlds/mg/1.0.0/conversion.json").read_text())
    assert saved["config"]["convert"]["image_size"] == 28
    eps = rlds_reader(tmp_path / "rlds/mg/1.0.0")
    assert eps[0]["language"] == "stack the cubes" and eps[0]["meta"]["task"].decode() == "Lift_D0"
    assert eps[0]["steps"]["depth_external"].shape == (4, 28, 28)
    with pytest.raises(SystemExit):
        tyro.cli(
            mod.Args,
            args=["--inputs", "x", "--out", "y", "--name", "n", "--convert.rgb-source", "bad"],
        )


def test_convert_robocasa_then_label_depth_cli(tmp_path, rlds_reader):
    root = tmp_path / "Task/20250101/lerobot"
    fixtures.write_robocasa_lerobot(root, n_episodes=1, T=3, image_size=28, with_extras=False)
    conv = _load("convert_robocasa")
    conv.main(
        tyro.cli(
            conv.Args,
            args=[
                "--inputs",
                str(root),
                "--out",
                str(tmp_path / "a"),
                "--name",
                "rc",
                "--convert.image-size",
                "28",
            ],
        )
    )
    (ep,) = rlds_reader(tmp_path / "a/rc/1.0.0")
    assert not bool(ep["meta"]["has_depth"])
    lab = _load("label_depth")
    args = tyro.cli(
        lab.Args,
        args=[
            "--src", str(tmp_path / "a/rc/1.0.0"),
            "--out", str(tmp_path / "b"),
            "--label.model", "da3-small",
            "--label.random-init",
            "--label.process-res", "28",
            "--label.dtype", "float32",
        ],
    )  # fmt: skip
    s = lab.main(args)
    assert s["splits"]["train"]["episodes_labelled"] == 1 and s["frames"] == 6
    (ep,) = rlds_reader(tmp_path / "b/rc/1.0.0")
    assert bool(ep["meta"]["has_depth"]) and (ep["steps"]["depth_wrist"] > 0).all()
    assert np.array_equal(ep["steps"]["intrinsics_external"], np.zeros((3, 3, 3)))
    saved = json.loads((tmp_path / "b/rc/1.0.0/labelling.json").read_text())
    assert saved["config"]["label"]["model"] == "da3-small"


def test_convert_mimicgen_cli_also_writes_arrayrecord(tmp_path):
    from gam_jax.data import episode_record

    fixtures.write_robomimic_hdf5(tmp_path / "stack_d1.hdf5", n_demos=2, T=4, image_size=16)
    mod = _load("convert_mimicgen")
    args = tyro.cli(
        mod.Args,
        args=[
            "--inputs", str(tmp_path / "stack_d1.hdf5"),
            "--out", str(tmp_path / "rlds"),
            "--name", "mimicgen_cli",
            "--convert.image-size", "28",
            "--arrayrecord", str(tmp_path / "ar"),
        ],
    )  # fmt: skip
    mod.main(args)
    info = episode_record.Info.read(tmp_path / "ar/mimicgen_cli/1.0.0")
    assert info.splits["train"].num_steps == [4, 4] and info.has_depth
