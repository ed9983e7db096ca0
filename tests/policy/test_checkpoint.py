"""save_policy / load_policy: a policy directory and a reference .pt give the same actions
as the Policy they were saved from (gam-small, 28 px, a tiny random HF T5)."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from gam_jax.models import t5 as t5_lib
from gam_jax.policy import Policy, PolicyConfig, load_policy, save_policy
from gam_jax.weights import gam_reference
from gam_jax.weights import t5 as t5_weights
from tests.policy.tiny import (
    ACTION_STATS,
    PROPRIO_STATS,
    T5_VOCAB,
    E,
    L,
    S,
    config_and_params,
    write_t5,
)

pytest.importorskip("transformers")

N = 2
TASKS = ["put the bowl on the plate", "open the drawer"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("policy")
    write_t5(tmp / "t5")
    cfg, params = config_and_params()
    t5_cfg, t5_params = t5_weights.load(tmp / "t5", max_length=L)
    text = t5_lib.TextEncoder(t5_params, t5_cfg, t5_lib.ByteTokenizer(L, vocab_size=T5_VOCAB))
    direct = Policy(
        cfg, params, ACTION_STATS, PROPRIO_STATS, language_encoder=text,
        policy_config=PolicyConfig(num_envs=N),
    )  # fmt: skip
    rng = np.random.default_rng(0)
    obs = [
        {
            "images": rng.integers(0, 256, (N, 2, S, S, 3), dtype=np.uint8),
            "proprio": rng.uniform(-1, 3, (N, 7)).astype(np.float32),
        }
        for _ in range(2)
    ]
    return tmp, cfg, params, direct, obs


def _actions(policy, obs):
    policy.reset(TASKS)
    return np.stack([policy.act(o) for o in obs])


def test_policy_directory_round_trip(setup):
    tmp, cfg, params, direct, obs = setup
    out = save_policy(
        tmp / "run" / "policy", cfg, params, ACTION_STATS, PROPRIO_STATS,
        t5=tmp / "t5", tokenizer="bytes", bundle_t5=True,
    )  # fmt: skip
    assert sorted(p.name for p in out.iterdir()) == ["params.safetensors", "policy.json", "t5"]
    loaded = load_policy(out, num_envs=N)
    assert loaded.config == cfg and loaded.num_envs == N
    want = _actions(direct, obs)
    np.testing.assert_allclose(_actions(loaded, obs), want, rtol=0, atol=1e-6)
    assert want.shape == (2, N, 4, 7) and np.ptp(want) > 0
    with pytest.raises(FileExistsError, match="overwrite"):
        save_policy(out, cfg, params, ACTION_STATS, t5=tmp / "t5")


def test_policy_directory_records_the_render_size(setup):
    """The camera side of the training frames (demonstrations rendered at 96 for an 84 px
    model) travels with the policy: launch/evaluate.py renders at it and resizes."""
    tmp, cfg, params, _, _ = setup
    out = save_policy(
        tmp / "rs" / "policy", cfg, params, ACTION_STATS, t5=tmp / "t5", tokenizer="bytes",
        render_size=cfg.image_size + 4,
    )  # fmt: skip
    loaded = load_policy(out, num_envs=N)
    assert loaded.render_size == cfg.image_size + 4
    assert loaded.with_options(prev_action="executed").render_size == cfg.image_size + 4
    same = save_policy(
        tmp / "rs2" / "policy", cfg, params, ACTION_STATS, t5=tmp / "t5", tokenizer="bytes",
        render_size=cfg.image_size,
    )  # fmt: skip
    assert "render_size" not in json.loads((same / "policy.json").read_text())
    assert load_policy(same, num_envs=N).render_size is None


def test_policy_directory_records_the_training_crop(setup):
    """The training frames' crop (area, wrist view cropped or not) travels with the policy:
    launch/evaluate.py centre-crops as much. Absent when not given."""
    tmp, cfg, params, _, _ = setup
    out = save_policy(
        tmp / "tc" / "policy", cfg, params, ACTION_STATS, t5=tmp / "t5", tokenizer="bytes",
        train_crop=(0.9, False),
    )  # fmt: skip
    assert json.loads((out / "policy.json").read_text())["train_crop"] == {
        "area": 0.9, "wrist": False}  # fmt: skip
    loaded = load_policy(out, num_envs=N)
    assert loaded.train_crop == (0.9, False)
    assert loaded.with_options(prev_action="executed").train_crop == (0.9, False)
    plain = save_policy(
        tmp / "tc2" / "policy", cfg, params, ACTION_STATS, t5=tmp / "t5", tokenizer="bytes"
    )
    assert "train_crop" not in json.loads((plain / "policy.json").read_text())
    assert load_policy(plain, num_envs=N).train_crop is None
    with pytest.raises(ValueError, match="train_crop area must be in"):
        save_policy(
            tmp / "tc3" / "policy", cfg, params, ACTION_STATS, t5=tmp / "t5",
            tokenizer="bytes", train_crop=(1.5, True),
        )  # fmt: skip


def test_reference_checkpoint_loads_as_policy(setup):
    tmp, cfg, params, direct, obs = setup
    path = tmp / "0001000.pt"
    torch.save(
        gam_reference.to_checkpoint(params, cfg, {"d": ACTION_STATS}, {"d": PROPRIO_STATS}), path
    )
    loaded = load_policy(path, num_envs=N, t5=tmp / "t5", tokenizer="bytes")
    np.testing.assert_allclose(_actions(loaded, obs), _actions(direct, obs), rtol=0, atol=1e-6)


def test_bad_sources_name_the_problem(setup, tmp_path):
    tmp, cfg, params, _, _ = setup
    with pytest.raises(FileNotFoundError, match="policy checkpoint not found"):
        load_policy(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no policy.json"):
        load_policy(tmp_path)
    (tmp_path / "weights.npz").write_bytes(b"")
    with pytest.raises(ValueError, match="not a policy directory or a reference checkpoint"):
        load_policy(tmp_path / "weights.npz")
    # The T5 must produce the width the predictor was trained on.
    wide = cfg.replace(predictor=dataclasses.replace(cfg.predictor, language_dim=2 * E))
    with pytest.raises(ValueError, match=f"d_model {E}, but the policy was trained on {2 * E}"):
        load_policy(
            save_policy(tmp_path / "p", wide, params, ACTION_STATS, t5=tmp / "t5"),
            t5=tmp / "t5", tokenizer="bytes",
        )  # fmt: skip
    # A t5-base policy must not silently fall back to byte ids.
    with pytest.raises(FileNotFoundError, match="no T5 tokenizer"):
        load_policy(save_policy(tmp_path / "q", cfg, params, ACTION_STATS, t5=tmp / "t5"))


def test_step_dir_names_round_trip_and_reject_others():
    from gam_jax.policy.checkpoint import step_dir_name, step_of_dir

    assert step_dir_name(12) == "policy_12"
    assert step_of_dir("runs/x/" + step_dir_name(12)) == 12
    for name in ("policy_", "policy_x", "xpolicy_3", ".policy_4", "policy_1_2", "params"):
        assert step_of_dir(name) is None, name
