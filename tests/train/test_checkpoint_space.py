"""A checkpoint that cannot fit is refused before orbax starts writing, in one line."""

from __future__ import annotations

import collections
import shutil

import jax.numpy as jnp
import pytest

from gam_jax.train import checkpoints as ckpt_lib
from gam_jax.train.config import CheckpointConfig
from gam_jax.utils.cli import UserError

Usage = collections.namedtuple("Usage", "total used free")


def _state():
    return {"w": jnp.ones((256, 1024), jnp.float32), "b": jnp.zeros((1024,), jnp.bfloat16)}


def test_tree_bytes_counts_every_array():
    assert ckpt_lib.tree_bytes(_state()) == 256 * 1024 * 4 + 1024 * 2
    assert ckpt_lib.tree_bytes({"n": None, "i": 3}) == 0


def test_save_refuses_when_the_disk_is_too_small(tmp_path, monkeypatch):
    ck = ckpt_lib.Checkpoints(tmp_path, CheckpointConfig(keep=3, async_save=False), with_data=False)
    free = ckpt_lib.SPACE_MARGIN // 2
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**12, 10**12 - free, free))
    with pytest.raises(ckpt_lib.DiskSpaceError) as e:
        ck.save(7, _state(), {"step": 7})
    msg = str(e.value)
    assert isinstance(e.value, UserError)  # launch scripts print it as one error line
    assert "checkpoint 7" in msg and str(tmp_path / "checkpoints") in msg
    assert "0.1 GB free" in msg and "--checkpoint.keep, now 3" in msg
    assert not any((tmp_path / "checkpoints").glob("7*"))  # nothing half-written
    ck.close()


def test_save_goes_ahead_with_room(tmp_path, monkeypatch):
    ck = ckpt_lib.Checkpoints(tmp_path, CheckpointConfig(keep=3, async_save=False), with_data=False)
    free = ckpt_lib.SPACE_MARGIN + ckpt_lib.tree_bytes(_state()) + 1
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**12, 10**12 - free, free))
    ck.save(7, _state(), {"step": 7})
    ck.wait()
    assert ck.steps() == [7]
    ck.close()


def test_check_space_looks_at_the_nearest_existing_parent(tmp_path):
    ckpt_lib.check_space(tmp_path / "not" / "yet", 1, "policy_3")  # no FileNotFoundError


def test_space_warning_counts_kept_checkpoints_and_policies(tmp_path, monkeypatch):
    import jax

    from gam_jax.train.state import TrainState

    sds = jax.ShapeDtypeStruct
    target = TrainState(
        step=sds((), jnp.int32),
        params={"w": sds((1000, 1000), jnp.float32)},  # 4 MB
        frozen={"f": sds((1000, 1000), jnp.bfloat16)},  # 2 MB, 4 MB as fp32
        opt_state={"mu": sds((1000, 1000), jnp.float32), "nu": sds((1000, 1000), jnp.float32)},
        rng=sds((2,), jnp.uint32),
        skipped=sds((), jnp.int32),
    )
    state = ckpt_lib.tree_bytes(target)
    assert state == 4 * 10**6 * 3 + 2 * 10**6 + 8 + 8
    need = 3 * (state + 8 * 10**6)  # keep 2 (+1 being written), policies as fp32
    for free, warned in ((need, False), (need - 1, True)):
        monkeypatch.setattr(shutil, "disk_usage", lambda p, f=free: Usage(10**12, 0, f))
        w = ckpt_lib.space_warning(tmp_path, CheckpointConfig(keep=2), target)
        assert (w is not None) == warned, w
    assert "keeping 2 checkpoints" in w and "--checkpoint.keep" in w and str(tmp_path) in w
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**12, 0, 3 * state))
    assert ckpt_lib.space_warning(tmp_path, CheckpointConfig(keep=2, policy=False), target) is None
