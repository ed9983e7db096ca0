"""Periodic MJX evaluation during training (gam_jax.train.evaluation).

The fast tests check the settings and the scalars without simulating; the slow one trains
the tiny model with ``eval.every=2`` in a subprocess (MJX-Warp can hang the interpreter at
exit) and reads the success rates back from the TensorBoard events.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from gam_jax.sim import evaluator as sim_eval
from gam_jax.sim import tasks
from gam_jax.train import config as C
from gam_jax.train import evaluation
from tests.train import tiny
from tests.train.conftest import ROOT, worker_env

EVAL_TIMEOUT = 2400  # seconds: ~3 min on 2 quiet cores, 18 min measured under load 15


def tb_scalars(directory) -> dict[str, dict[int, float]]:
    """``{tag: {step: value}}`` of the TensorBoard event files in ``directory``."""
    from tensorboardX.proto import event_pb2

    out: dict[str, dict[int, float]] = {}
    for path in sorted(directory.glob("events.out.tfevents.*")):
        data, i = path.read_bytes(), 0
        while i + 12 <= len(data):  # TFRecord: u64 length, u32 crc, payload, u32 crc
            (n,) = struct.unpack("<Q", data[i : i + 8])
            event = event_pb2.Event.FromString(data[i + 12 : i + 12 + n])
            i += 12 + n + 4
            for v in event.summary.value:
                if v.HasField("simple_value"):
                    out.setdefault(v.tag, {})[event.step] = v.simple_value
    return out


def eval_config(tmp_path, **kw):
    return tiny.train_config(tmp_path, eval=C.EvalConfig(every=2, **kw))


def test_sim_config_follows_the_run():
    cfg = eval_config("/tmp/x", suite="lift_can,open_drawer", episodes=3).replace(seed=7)
    s = evaluation.sim_config(cfg)
    assert (s.suite, s.episodes, s.chunk, s.seed) == ("lift_can,open_drawer", 3, 4, 7)
    assert s.perturb == () and s.video_envs == 0  # nominal scenes only
    assert evaluation.policy_model_config(cfg).backbone.param_dtype == "float32"


def test_evaluator_is_lazy_and_sized_by_the_plan(tmp_path):
    ev = evaluation.PeriodicEval(
        eval_config(tmp_path, suite="lift_can", episodes=3, num_envs=20), {}, language=object()
    )
    assert ev._env is None  # nothing simulated or compiled before the first evaluation
    assert ev.num_envs == 3  # never more worlds than episodes
    ev = evaluation.PeriodicEval(
        eval_config(tmp_path, suite="all", episodes=10, num_envs=64), {}, language=object()
    )
    assert ev.num_envs == 50  # 100 episodes on at most 64 worlds: 2 batches of 50


def test_bad_suite_fails_at_construction(tmp_path):
    with pytest.raises(ValueError, match="lift_cup"):
        evaluation.PeriodicEval(eval_config(tmp_path, suite="lift_cup"), {}, language=object())


def test_language_model_needs_the_encoder(tmp_path):
    with pytest.raises(ValueError, match="language"):
        evaluation.PeriodicEval(eval_config(tmp_path, suite="lift_can"), {}, language=None)


def test_scalars_per_task_and_mean():
    ids = tasks.task_ids(["lift_can", "lift_can", "open_drawer", "open_drawer"])
    results = {
        "task": ids,
        "axis": np.full(4, -1, np.int32),
        "level": np.zeros(4, np.int32),
        "success": np.array([True, False, True, True]),
        "length": np.array([50, 160, 80, 90], np.int32),
        "failed": np.zeros(4, bool),
    }
    out = evaluation.scalars(sim_eval.summarize(results))
    assert out == {
        "eval/success/lift_can": 0.5,
        "eval/success/open_drawer": 1.0,
        "eval/success_mean": 0.75,
    }


# ------------------------------------------------------------------- final evaluation
def test_final_sim_config_follows_the_run():
    cfg = tiny.train_config(
        "/tmp/x",
        eval=C.EvalConfig(final=True, final_suite="lift_can", final_episodes=3, final_seed=5),
    )
    s = evaluation.final_sim_config(cfg)
    assert (s.suite, s.episodes, s.chunk, s.seed, s.perturb) == ("lift_can", 3, 4, 5, ("camera:3",))
    assert s.video_envs == 8 and evaluation.final_sim_config(cfg, num_envs=6).video_envs == 6
    # 3 episodes x (nominal + camera:3) on at most 20 worlds: one batch of 6.
    assert sim_eval.batch_size(s, cfg.eval.num_envs) == 6


def test_evaluations_render_at_the_demonstrations_side():
    """first-hour-gpu trains at 84 px on demonstrations rendered at 96 and bicubically
    resized by the pipeline: its evaluations render at 96 and resize to 84 the same way.
    (A gam-tiny policy overfit on lift_can, 32 -> 28 px: teacher-forced action L1 0.144 on
    frames rendered at 28, 0.093 on frames rendered at 32 and resized, 0.090 on the
    pipeline's own frames of the same states.) The CPU demo renders and trains at 56 (no
    resize); synthetic-data runs render at the model's side."""
    gpu = C.get_config("first-hour-gpu")
    assert (gpu.model.image_size, gpu.demos.image_size) == (84, 96)
    assert C.demo_image_size(gpu) == evaluation.render_size(gpu) == 96
    assert evaluation.final_sim_config(gpu).image_size == 84
    assert evaluation.sim_config(gpu).image_size == 84
    demo = C.get_config("demo")
    assert evaluation.render_size(demo) == demo.model.image_size == 56
    assert evaluation.final_sim_config(demo).image_size is None
    synthetic = tiny.train_config("/tmp/x")
    assert synthetic.source == "synthetic"
    assert evaluation.render_size(synthetic) == synthetic.model.image_size
    assert evaluation.sim_config(synthetic).image_size is None


def test_evaluations_crop_as_training_cropped():
    """Training crops 0.9 of the external view's area at random places and leaves the wrist
    view whole (first-hour-gpu's augmentation): evaluations centre-crop the external view
    as much and leave the wrist view whole, so the field of view is the trained one
    (uncropped frames are 1 / sqrt(0.9) = 5.4 % wider). Synthetic runs are not cropped."""
    gpu = C.get_config("first-hour-gpu")
    aug = gpu.data.augment
    assert (aug.crop_area, aug.crop_wrist) == (0.9, False)
    for s in (evaluation.final_sim_config(gpu), evaluation.sim_config(gpu)):
        assert (s.crop_area, s.crop_wrist) == (0.9, False)
    synthetic = tiny.train_config("/tmp/x")
    assert evaluation.train_crop(synthetic) is None
    s = evaluation.final_sim_config(synthetic)
    assert (s.crop_area, s.crop_wrist) == (1.0, True)


def test_render_size_is_the_recorded_side_of_the_episode_records(tmp_path):
    """Episode records written by the simulator say their camera side (gam_episodes.json,
    source.image_size): a run on them evaluates at that side, whatever ``demos`` says."""
    import dataclasses

    from gam_jax.data.sim_records import SimRecordWriter
    from gam_jax.train import policies

    T, R = 3, 24
    rng = np.random.default_rng(0)
    steps = {
        "image_external": rng.integers(0, 256, (T, R, R, 3), dtype=np.uint8),
        "image_wrist": rng.integers(0, 256, (T, R, R, 3), dtype=np.uint8),
        "proprio": rng.normal(size=(T, 7)).astype(np.float32),
        "action": rng.normal(size=(T, 7)).astype(np.float32),
    }
    with SimRecordWriter(tmp_path, "gam_sim", image_size=R) as w:
        w.add_episode("episode_0000000", steps, language="pick up the yellow can")
    gpu = C.get_config("first-hour-gpu")
    run = gpu.replace(data=dataclasses.replace(gpu.data, data_dir=str(tmp_path)))
    assert policies.render_size(run) == evaluation.render_size(run) == R
    assert evaluation.final_sim_config(run).image_size == 84


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(final_suite="lift_cup"), "EvalConfig.final_suite.*lift_cup"),
        (dict(final_perturb=("camera:7",)), "EvalConfig.final_perturb.*1..5"),
        (dict(final_perturb=("zoom",)), "EvalConfig.final_perturb.*zoom"),
        (dict(final_episodes=0), "EvalConfig.final_episodes"),
        (dict(final_video_envs=-1), "EvalConfig.final_video_envs"),
    ],
)
def test_bad_final_settings_name_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        C.EvalConfig(final=True, **kw)


def test_giant_presets_skip_the_final_evaluation():
    assert C.get_config("demo").eval.final and C.get_config("first-hour-gpu").eval.final
    assert not C.get_config("gam-giant-pretrain").eval.final
    assert not C.get_config("gam-giant-posttrain").eval.final


def test_suite_rates_and_table():
    """Per suite (nominal, camera:3) over all its tasks and per task; the table's rows and
    columns carry the same numbers as percentages."""
    from gam_jax.sim import perturb, report

    names = ["lift_can", "lift_can", "open_drawer", "open_drawer"]
    cam = perturb.AXES.index("camera")
    results = {
        "task": tasks.task_ids(names * 2),
        "axis": np.array([perturb.NONE] * 4 + [cam] * 4, np.int32),
        "level": np.array([0] * 4 + [3] * 4, np.int32),
        "success": np.array([1, 0, 1, 1, 0, 0, 1, 0], bool),
    }
    suites = report.suite_rates(results)
    assert list(suites) == ["nominal", "camera:3"]
    assert suites["nominal"]["success_rate"] == 0.75 and suites["nominal"]["episodes"] == 4
    assert suites["camera:3"]["per_task"] == {"lift_can": 0.0, "open_drawer": 0.5}
    assert (suites["camera:3"]["axis"], suites["camera:3"]["level"]) == ("camera", 3)
    rows = {line.split()[0]: line.split()[1:] for line in report.success_table(suites).splitlines()}
    assert rows["task"] == ["nominal", "camera:3"]
    assert rows["lift_can"] == ["50%", "0%"] and rows["open_drawer"] == ["100%", "50%"]
    assert rows["all"] == ["tasks", "75%", "25%"] and rows["episodes"] == ["4", "4"]


def test_loss_curve_png(tmp_path):
    from PIL import Image

    from gam_jax.train import plots

    steps = np.arange(1, 101)
    losses = 5 * np.exp(-steps / 30) + 0.3
    losses[10] = np.nan  # left out, not an error
    path = plots.loss_curve(steps, losses, tmp_path / "plots" / "loss.png")
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape == (plots.SIZE[1], plots.SIZE[0], 3)
    assert (np.abs(img.astype(int) - plots.SMOOTH).sum(-1) < 30).sum() > 200  # the curve
    # Losses from 0.3 to 5 span > 10x: a log axis with 1-2-5 ticks.
    assert np.allclose(plots._log_ticks(np.log10(0.3), np.log10(5.3)), np.log10([0.5, 1, 2, 5]))
    with pytest.raises(ValueError, match="no finite loss"):
        plots.loss_curve([1, 2], [np.nan, np.inf], tmp_path / "x.png")
    # A label left of the tick values (the y axis' "loss", drawn rotated): dark pixels in
    # the strip x < 20 around the plot's middle height.
    strip = img[plots.MARGIN[2] : plots.SIZE[1] - plots.MARGIN[3], :20]
    assert (strip.sum(-1) < 300).sum() > 20


def test_loss_curve_legend_names_raw_and_smoothed():
    from gam_jax.train import plots

    losses = np.array([4.0, 3.5, 3.3491])
    raw, avg = plots.legend(losses, plots.ema(losses, 2), 2)
    assert "per step" in raw and "last 3.3491" in raw  # the console's number, as printed
    assert avg.startswith("moving average") and "3.3491" not in avg


@pytest.mark.slow
@pytest.mark.timeout(EVAL_TIMEOUT + 120)
def test_training_logs_success_rates(tmp_path):
    """4 steps of the tiny model, eval every 2 (1 lift_can episode): the success keys are
    logged at steps 2 and 4, from one environment built once."""
    work = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "tests.train._eval_worker", str(work)],
        capture_output=True,
        text=True,
        timeout=EVAL_TIMEOUT,
        cwd=ROOT,
        env=worker_env(devices=2),
    )
    tail = "\n".join((proc.stdout + proc.stderr).splitlines()[-40:])
    assert proc.returncode == 0, tail
    info = json.loads((work / "worker.json").read_text())
    assert info["step"] == 4 and info["env_builds"] == 1, info
    tb = tb_scalars(work / "tb")
    assert sorted(tb["loss"]) == [1, 2, 3, 4]
    rate = tb["eval/success/lift_can"]
    assert sorted(rate) == [2, 4]  # every 2 steps, nothing in between
    assert all(v in (0.0, 1.0) for v in rate.values())  # one episode each
    assert tb["eval/success_mean"] == rate
    assert all(v > 0 for v in tb["eval/seconds"].values())
    assert not [k for k in tb if k.startswith("eval/success/") and k != "eval/success/lift_can"]
    print(f"eval worker: {info['seconds']:.0f} s, eval seconds {tb['eval/seconds']}")
