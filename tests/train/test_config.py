"""TrainConfig: presets, one source of geometry, the command line of launch/pretrain.py,
JSON round trips and errors that name the field (no compilation)."""

import dataclasses
import json
import sys
from pathlib import Path

import pytest

from gam_jax.models import gam
from gam_jax.train import PRESET_NAMES, get_config, load_run_config
from gam_jax.train import config as C
from gam_jax.utils.config import from_dict, to_dict

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "launch"))
import pretrain  # noqa: E402


# ----------------------------------------------------------------------------- presets
@pytest.mark.parametrize("name", PRESET_NAMES)
def test_presets_construct_with_the_geometry_of_their_model(name):
    cfg = get_config(name)
    assert isinstance(cfg, C.TrainConfig) and cfg.name == name
    m, d = cfg.model, cfg.data
    assert (d.window.H, d.window.C, d.augment.image_size) == (m.history, m.chunk, m.image_size)
    # Rebuilding from the fields validates again and changes nothing.
    assert C.TrainConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}) == cfg


def test_preset_recipes():
    pre, post, demo = (get_config(n) for n in ("gam-giant-pretrain", "gam-giant-posttrain", "demo"))
    assert (pre.model.history, pre.model.chunk, pre.batch_size) == (4, 8, 1024)
    assert pre.optim.lr == 5.16e-5 and pre.optim.lr * pre.optim.lr_mult_predictor == 5.16e-4
    assert pre.optim.eps == 1e-6 and pre.optim.clip_norm == 1.0 and pre.optim.schedule == "constant"
    assert post.model.history == 1 and post.data.window.H == 1
    o = post.optim
    assert (o.lr, o.lr_mult_action_head, o.lr_mult_predictor, o.warmup_steps) == (
        5e-5,
        10,
        0.2,
        500,
    )
    assert (o.schedule, o.final_lr_fraction, o.weight_decay, o.clip_norm) == ("cosine", 0.01, 0, 1)
    assert len(post.data.mixture.datasets) == 1  # one benchmark dataset
    assert demo.model.backbone.name == "da3-small"


def test_unknown_preset_lists_the_valid_ones():
    with pytest.raises(ValueError, match="gam-giant-pretrain"):
        get_config("gam-huge")


# ---------------------------------------------------------------------------- geometry
def test_data_geometry_follows_the_model():
    model = gam.get_config("gam-small", history=1, chunk=4, image_size=28)
    cfg = C.TrainConfig(model=model)
    assert cfg.data.window.H == 1 and cfg.data.window.C == 4
    assert cfg.data.augment.image_size == 28
    # A data config built for other geometry is overwritten, not trusted.
    stale = dataclasses.replace(cfg.data, window=dataclasses.replace(cfg.data.window, H=4, C=8))
    assert C.TrainConfig(model=model, data=stale).data.window.H == 1


def test_check_geometry_overrides_names_both_fields():
    cfg = C.TrainConfig(model=gam.get_config("gam-small", history=2))
    C.check_geometry_overrides(cfg, {"data.window.H": 2})  # agrees: fine
    with pytest.raises(ValueError, match=r"data\.window\.H=4.*model\.history=2"):
        C.check_geometry_overrides(cfg, {"data.window.H": 4})
    with pytest.raises(ValueError, match=r"data\.augment\.image_size=56.*model\.image_size"):
        C.check_geometry_overrides(cfg, {"data.augment.image_size": 56})


def test_model_layout_must_match_the_data_pipeline():
    model = gam.get_config("gam-small").replace(action_dim=6)
    with pytest.raises(ValueError, match=r"model\.action_dim=6"):
        C.TrainConfig(model=model)


# ------------------------------------------------------------------------ command line
def test_split_preset():
    assert pretrain.split_preset(["--steps", "3"], "demo") == ("demo", ["--steps", "3"])
    assert pretrain.split_preset(["--preset", "gam-giant-pretrain", "--steps", "3"], "demo") == (
        "gam-giant-pretrain",
        ["--steps", "3"],
    )
    assert pretrain.split_preset(["--steps=3", "--preset=x"], "demo") == ("x", ["--steps=3"])


def test_explicit_values():
    fields = ["data.window.H", "data.window.C", "data.augment.image_size"]
    argv = ["--data.window.H", "4", "--data.window.C=8", "--data.augment.image-size", "56"]
    assert pretrain.explicit_values(argv, fields) == {
        "data.window.H": "4",
        "data.window.C": "8",
        "data.augment.image_size": "56",
    }
    assert pretrain.explicit_values(["--model.history", "4"], fields) == {}


def test_parse_rejects_a_data_geometry_that_disagrees_with_the_model():
    with pytest.raises(ValueError) as e:
        pretrain.parse(["--data.window.H", "4", "--model.history", "2"])
    assert "data.window.H" in str(e.value) and "model.history" in str(e.value)


def test_parse_applies_overrides_and_the_model_geometry():
    cfg, preset = pretrain.parse(["--model.history", "1", "--steps", "7", "--data.window.H", "1"])
    assert preset == "demo" and cfg.steps == 7
    assert cfg.model.history == cfg.data.window.H == 1
    cfg, preset = pretrain.parse([], default_preset="gam-giant-posttrain")
    assert preset == "gam-giant-posttrain" and cfg == get_config("gam-giant-posttrain")


# -------------------------------------------------------------------------------- JSON
@pytest.mark.parametrize("name", PRESET_NAMES)
def test_json_round_trip(name):
    cfg = get_config(name).replace(eval=C.EvalConfig(every=5, suite="lift_can"))
    text = json.dumps(to_dict(cfg))
    assert from_dict(C.TrainConfig, json.loads(text)) == cfg


def test_load_run_config(tmp_path):
    cfg = get_config("demo").replace(workdir=str(tmp_path), steps=3)
    (tmp_path / "config.json").write_text(json.dumps(to_dict(cfg)))
    assert load_run_config(tmp_path) == cfg
    with pytest.raises(FileNotFoundError, match="no config.json"):
        load_run_config(tmp_path / "missing")


def test_unknown_json_key_is_named():
    d = to_dict(get_config("demo"))
    d["optim"]["learning_rate"] = 1e-3
    with pytest.raises(ValueError, match="learning_rate"):
        from_dict(C.TrainConfig, d)


# ------------------------------------------------------------------------- bad values
@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: C.OptimConfig(lr=-1.0), "OptimConfig.lr"),
        (lambda: C.OptimConfig(schedule="linear"), "OptimConfig.schedule"),
        (lambda: C.OptimConfig(warmup_steps=-1), "OptimConfig.warmup_steps"),
        (lambda: C.OptimConfig(final_lr_fraction=2.0), "OptimConfig.final_lr_fraction"),
        (lambda: C.OptimConfig(b2=1.0), "OptimConfig.b2"),
        (lambda: C.OptimConfig(eps=0.0), "OptimConfig.eps"),
        (lambda: C.OptimConfig(clip_norm=-1.0), "OptimConfig.clip_norm"),
        (lambda: C.MeshConfig(data=0), "MeshConfig.data"),
        (lambda: C.MeshConfig(data=-1, fsdp=-1), "MeshConfig.fsdp"),
        (lambda: C.MeshConfig(rules=("blocks",)), r"MeshConfig.rules\[0\]"),
        (lambda: C.CheckpointConfig(every=0), "CheckpointConfig.every"),
        (lambda: C.CheckpointConfig(keep_period=-1), "CheckpointConfig.keep_period"),
        (lambda: C.LogConfig(every=0), "LogConfig.every"),
        (lambda: C.LogConfig(depth_image_every=-1), "LogConfig.depth_image_every"),
        (lambda: C.EvalConfig(every=-1), "EvalConfig.every"),
        (lambda: C.EvalConfig(episodes=0), "EvalConfig.episodes"),
        (lambda: C.EvalConfig(num_envs=0), "EvalConfig.num_envs"),
        (lambda: C.TrainConfig(batch_size=0), "TrainConfig.batch_size"),
        (lambda: C.TrainConfig(steps=-1), "TrainConfig.steps"),
        (lambda: C.TrainConfig(source="parquet"), "TrainConfig.source"),
        (lambda: C.TrainConfig(on_nonfinite="ignore"), "TrainConfig.on_nonfinite"),
        (lambda: C.TrainConfig(frozen_dtype="float16"), "TrainConfig.frozen_dtype"),
        (lambda: C.TrainConfig(init=C.InitConfig(da3="a", gam="b")), "TrainConfig.init"),
    ],
)
def test_bad_values_name_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_bad_value_in_json_is_named():
    d = to_dict(get_config("demo"))
    d["optim"]["eps"] = -1.0
    with pytest.raises(ValueError, match="OptimConfig.eps"):
        from_dict(C.TrainConfig, d)
