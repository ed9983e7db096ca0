"""launch/pretrain.py's demonstration stage writes the format the data backend reads: RLDS
for tfds (the demo preset), episode records without TensorFlow for grain and device
(first-hour-gpu); when the dataset counts as present; the error for an RLDS set where
records are wanted."""

import dataclasses
import sys
from pathlib import Path

import pytest

from gam_jax.data import episode_record as er
from gam_jax.train import get_config
from gam_jax.utils.cli import UserError

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "launch"))
import pretrain  # noqa: E402


def test_presets_pick_their_backend():
    assert get_config("first-hour-gpu").data.backend == "device"
    assert get_config("first-hour-gpu").data.reads_episode_records
    assert get_config("demo").data.backend == "tfds"


def test_grain_demonstrations_are_written_as_episode_records(tmp_path):
    cfg = get_config("first-hour-gpu")
    cfg = cfg.replace(demos=dataclasses.replace(cfg.demos, suite="lift_can"))
    cmd = pretrain.demo_command(cfg, tmp_path)
    i = cmd.index("--arrayrecord")
    assert "--no-rlds" in cmd and cmd[i + 1] == str(tmp_path)
    assert cmd[cmd.index("--suite") + 1] == "lift_can"
    assert cmd[cmd.index("--image-size") + 1] == "96"  # max(demos 96, model 84)
    tfds_cmd = pretrain.demo_command(get_config("demo"), tmp_path)
    assert "--no-rlds" not in tfds_cmd and "--arrayrecord" not in tfds_cmd


def test_when_grain_demonstrations_count_as_present(tmp_path):
    cfg = get_config("first-hour-gpu")
    assert pretrain.demo_data_missing(cfg, tmp_path)
    part = tmp_path / "gam_sim" / "1.0.0"
    part.mkdir(parents=True)
    (part / "gam_sim-train.array_record-00000-of-00001").write_bytes(b"")
    assert pretrain.demo_data_missing(cfg, tmp_path)  # part-written: make_demos resumes it
    (part / er.INFO_FILE).write_text("{}")
    assert not pretrain.demo_data_missing(cfg, tmp_path)


def test_an_rlds_set_in_the_way_of_grain_is_named(tmp_path):
    rlds = tmp_path / "gam_sim" / "1.0.0"
    rlds.mkdir(parents=True)
    (rlds / "dataset_info.json").write_text("{}")
    assert not pretrain.demo_data_missing(get_config("demo"), tmp_path)  # tfds reads it
    with pytest.raises(UserError, match=r"holds an RLDS dataset.*--data.data-dir"):
        pretrain.demo_data_missing(get_config("first-hour-gpu"), tmp_path)


def test_demonstrations_of_the_old_proprio_convention_are_refused(tmp_path):
    d = tmp_path / "gam_sim" / "1.0.0"
    d.mkdir(parents=True)
    (d / "make_demos.json").write_text('{"expert_success": {}}')  # written before the change
    with pytest.raises(UserError, match="proprio rotations as 'axis_angle"):
        pretrain.check_demo_convention(tmp_path)
    (d / "make_demos.json").write_text('{"proprio_rotation": "rotvec_down"}')
    pretrain.check_demo_convention(tmp_path)  # the current convention passes


def test_demonstrations_of_other_execution_noise_are_refused(tmp_path):
    d = tmp_path / "gam_sim" / "1.0.0"
    d.mkdir(parents=True)
    clean = '{"proprio_rotation": "rotvec_down", "args": {"episodes": 3}}'  # before the option
    (d / "make_demos.json").write_text(clean)
    cfg = get_config("demo")
    pretrain.check_demo_convention(tmp_path, cfg.demos)  # clean and clean
    noisy = dataclasses.replace(cfg.demos, action_noise=0.1, noise_hold=8)
    with pytest.raises(
        UserError, match=r"--action-noise 0.0 --noise-hold 1.*--demos.action-noise 0.1"
    ):
        pretrain.check_demo_convention(tmp_path, noisy)
    (d / "make_demos.json").write_text(
        '{"proprio_rotation": "rotvec_down", "args": {"action_noise": 0.1, "noise_hold": 8}}'
    )
    pretrain.check_demo_convention(tmp_path, noisy)
    with pytest.raises(UserError, match="--noise-hold 8"):
        pretrain.check_demo_convention(tmp_path, dataclasses.replace(noisy, noise_hold=1))
    with pytest.raises(UserError, match="--action-noise 0.1"):
        pretrain.check_demo_convention(tmp_path, cfg.demos)


def test_demo_command_passes_the_execution_noise(tmp_path):
    cfg = get_config("first-hour-gpu")
    assert "--action-noise" not in pretrain.demo_command(cfg, tmp_path)
    cfg = cfg.replace(demos=dataclasses.replace(cfg.demos, action_noise=0.05, noise_hold=8))
    cmd = pretrain.demo_command(cfg, tmp_path)
    i = cmd.index("--action-noise")
    assert cmd[i + 1 : i + 4] == ["0.05", "--noise-hold", "8"]
    with pytest.raises(ValueError, match="action_noise"):
        dataclasses.replace(cfg.demos, action_noise=-0.1)
    with pytest.raises(ValueError, match="noise_hold"):
        dataclasses.replace(cfg.demos, noise_hold=0)
