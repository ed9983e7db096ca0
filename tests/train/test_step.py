"""The training step: sharded equals single-device, frozen params carry no optimizer
state, a non-finite step stops the run (or is skipped) and is never checkpointed."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gam_jax.models.gam import GAM
from gam_jax.train import NonFiniteError, optim, train
from gam_jax.train import data as data_lib
from gam_jax.train import state as state_lib
from tests.train import tiny
from tests.train.conftest import run_worker


def test_one_step_on_data2_fsdp4_equals_one_device(tmp_path):
    out = run_worker("mesh_equal", tmp_path)
    assert out["devices"] == 8
    assert out["fsdp_sharded"] > 0  # the rules really split parameters over fsdp
    assert abs(out["loss_mesh"] - out["loss_one"]) <= 1e-5 * abs(out["loss_one"])
    assert out["param_diff"] < 1e-5


def test_state_keeps_optimizer_state_for_trainable_params_only():
    cfg = tiny.train_config("/tmp/unused", frozen_dtype="bfloat16")
    shapes = GAM(cfg.model).param_shapes()
    labels = state_lib.trainable_labels(shapes, cfg.model)
    opt = optim.make(cfg.optim, labels, cfg.steps)
    st = jax.eval_shape(
        lambda p: state_lib.create(p, cfg.model, opt, jnp.zeros(2, jnp.uint32), "bfloat16"), shapes
    )
    split = cfg.model.split_layer
    assert set(st.params["da3"]["backbone"]) == {
        f"blocks_{i}" for i in range(split + 1, cfg.model.backbone.depth)
    }
    assert "head" in st.frozen["da3"] and "head" not in st.params["da3"]
    assert all(x.dtype == jnp.bfloat16 for x in jax.tree_util.tree_leaves(st.frozen))
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(st.params))
    n_train = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(st.params))
    # Adam keeps mu and nu of each trained parameter, nothing of the frozen ones.
    n_opt = sum(
        int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(st.opt_state) if x.ndim > 0
    )
    assert n_opt == 2 * n_train
    merged = state_lib.merge(st.params, st.frozen)
    assert jax.tree_util.tree_structure(merged) == jax.tree_util.tree_structure(shapes)


def _nan_at(step_with_nan: int):
    orig = data_lib.SyntheticLoader.__next__

    def nxt(self):
        b = orig(self)
        if self.step == step_with_nan:
            b["proprio"][0, 0, 0] = np.nan
        return b

    return nxt


def test_nan_in_the_batch_stops_with_the_step_and_no_checkpoint(tmp_path, monkeypatch, t5_dir):
    monkeypatch.setattr(data_lib.SyntheticLoader, "__next__", _nan_at(3))
    cfg = tiny.train_config(tmp_path, steps=5, t5=t5_dir)
    cfg = cfg.replace(checkpoint=cfg.checkpoint.__class__(every=1, async_save=False))
    with pytest.raises(NonFiniteError, match=r"step 3: .*loss_action=nan"):
        train(cfg)
    steps = sorted(int(p.name) for p in (tmp_path / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == [1, 2]
    assert not (tmp_path / "policy_3").exists()


def test_skip_mode_counts_and_continues(tmp_path, monkeypatch, t5_dir):
    monkeypatch.setattr(data_lib.SyntheticLoader, "__next__", _nan_at(2))
    cfg = tiny.train_config(tmp_path, steps=3, t5=t5_dir, on_nonfinite="skip")
    out = train(cfg)
    assert out["step"] == 3 and out["skipped_updates"] == 1
    assert np.isnan(out["losses"][1]) and np.isfinite(out["losses"][2])


@pytest.mark.slow  # two compiles of the tiny step, ~60 s
def test_on_device_augmentation_happens_inside_the_step():
    """Data made with AugmentConfig.on_device carries its draws (aug_angle, aug_jitter): the
    step applies jit_augment.apply before the loss (the same loss as applying it outside),
    the draws change the loss, and a step without the AugmentConfig refuses such a batch."""
    from gam_jax.data import jit_augment
    from gam_jax.data.augment import AugmentConfig
    from gam_jax.models.gam.synthetic import random_batch
    from gam_jax.train.step import make_step, model_batch

    cfg = tiny.train_config("/tmp/unused", depth_loss=True)
    model = GAM(cfg.model)
    params = model.init(jax.random.key(0))
    labels = state_lib.trainable_labels(params, cfg.model)
    opt = optim.make(cfg.optim, labels, cfg.steps)
    state = state_lib.create(params, cfg.model, opt, jax.random.key(1), "float32")
    batch = model_batch(random_batch(cfg.model, 2, seed=3), cfg.model)
    B, F, V = batch["images"].shape[:3]
    rng = np.random.default_rng(4)
    drawn = {
        **batch,
        "aug_angle": np.float32([4.0, -3.0]),
        "aug_jitter": rng.random((B, F, V, 4), dtype=np.float32),
    }
    aug = AugmentConfig(image_size=cfg.model.image_size, on_device=True)
    loss = lambda step, b: float(step(state, b)[1]["loss"])  # noqa: E731
    without = jax.jit(make_step(cfg.model, opt))  # one compile for both batches below
    inside = loss(jax.jit(make_step(cfg.model, opt, augment=aug)), drawn)
    outside = loss(without, jit_augment.apply(drawn, aug))
    plain = loss(without, batch)
    # Fused inside the step's jit, a few pixels may round to the other uint8 level.
    assert inside == pytest.approx(outside, rel=2e-5)
    assert abs(inside - plain) > 1e-3 * abs(plain), (inside, plain)
    with pytest.raises(ValueError, match="no AugmentConfig"):
        loss(without, drawn)


def test_model_batch_keeps_the_draws_and_a_plain_step_refuses_them():
    """The draws of an on-device augmentation reach the step (model_batch keeps them), and a
    step made without the AugmentConfig refuses them at trace time instead of training on
    unaugmented frames."""
    from gam_jax.models.gam.synthetic import random_batch
    from gam_jax.train.step import AUG_KEYS, make_step, model_batch

    cfg = tiny.train_config("/tmp/unused")
    b = random_batch(cfg.model, 2, seed=0)
    b["aug_angle"], b["aug_jitter"] = np.zeros(2, np.float32), np.zeros((2, 1, 1, 4), np.float32)
    b["_episode"] = np.zeros(2)
    kept = model_batch(b, cfg.model)
    assert AUG_KEYS <= set(kept) and "_episode" not in kept
    shapes = GAM(cfg.model).param_shapes()
    opt = optim.make(cfg.optim, state_lib.trainable_labels(shapes, cfg.model), cfg.steps)
    st = jax.eval_shape(
        lambda p: state_lib.create(p, cfg.model, opt, jnp.zeros(2, jnp.uint32), "float32"), shapes
    )
    with pytest.raises(ValueError, match="no AugmentConfig"):
        jax.eval_shape(make_step(cfg.model, opt), st, kept)
