"""bench.fill (random state in a target's layout) and bench.stages (progress + JSON
rewritten after every stage): the pieces that keep a device call from returning empty."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.fill import random_train_state, random_tree
from bench.stages import Stages
from gam_jax.train.state import TrainState


def test_random_tree_keeps_layout_and_never_zeros():
    mesh = jax.sharding.Mesh(np.array(jax.devices()[:1]), ("x",))
    sh = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    target = {
        "da3": {"blocks": {"kernel": jax.ShapeDtypeStruct((3, 16, 32), jnp.float32, sharding=sh)},
                "norm": {"scale": jax.ShapeDtypeStruct((32,), jnp.float32)},
                "head": {"kernel": jax.ShapeDtypeStruct((8, 4), jnp.float32)}},
        "count": jax.ShapeDtypeStruct((), jnp.int32),
    }  # fmt: skip
    out = random_tree(target, dtype=jnp.bfloat16)
    k = out["da3"]["blocks"]["kernel"]
    assert (k.shape, k.dtype, k.sharding) == ((3, 16, 32), jnp.bfloat16, sh)
    assert out["da3"]["head"]["kernel"].dtype == jnp.float32  # the DPT head keeps its dtype
    kf = np.asarray(k, np.float32)
    assert np.count_nonzero(kf) > 0.99 * kf.size and np.isfinite(kf).all()
    assert abs(kf.std() - 0.02) < 0.003
    scale = np.asarray(out["da3"]["norm"]["scale"])
    assert abs(scale.mean() - 1.0) < 0.01
    assert int(out["count"]) == 0


def test_random_train_state_zero_moments_distinct_buffers():
    p = {
        "a": jax.ShapeDtypeStruct((64, 64), jnp.float32),
        "b": jax.ShapeDtypeStruct((64, 64), jnp.float32),
    }
    target = jax.eval_shape(
        lambda: TrainState(
            step=jnp.zeros((), jnp.int32), params=p, frozen={}, opt_state=(p, p),
            rng=jnp.zeros((2,), jnp.uint32), skipped=jnp.zeros((), jnp.int32),
        )
    )  # fmt: skip
    st = random_train_state(target)
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree_util.tree_leaves(st.opt_state))
    assert float(jnp.abs(st.params["a"]).max()) > 0
    ptrs = {x.unsafe_buffer_pointer() for x in jax.tree_util.tree_leaves(st)}
    assert len(ptrs) == len(jax.tree_util.tree_leaves(st))  # donation needs no aliasing


def test_stages_rewrite_json_after_each_stage_and_record_failures(tmp_path, capsys):
    out, log = tmp_path / "r.json", tmp_path / "r.log"
    run = Stages(out, log)
    rec = run.new_record(name="x")
    with run.stage("compile", rec):
        rec["v"] = 1
    assert json.loads(out.read_text())[0]["v"] == 1 and "compile_s" in rec
    with pytest.raises(ValueError):
        with run.stage("state", rec):
            raise ValueError("out of memory\nmore")
    saved = json.loads(out.read_text())[0]
    assert saved["error"] == "state: ValueError: out of memory"
    assert saved["stages"] == ["compile", "state"]
    with run.stage("memory", rec, soft=True):
        raise RuntimeError("no stats")
    assert json.loads(out.read_text())[0]["error"].startswith("memory: RuntimeError")
    lines = log.read_text().splitlines()
    assert lines[0].endswith("compile ...") and "s] compile done in" in lines[1]
    assert any("state FAILED" in x for x in lines)
