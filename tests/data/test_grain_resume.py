"""Grain backend: exact resume from the iterator state, also inside the orbax checkpoint."""

import dataclasses

import numpy as np
import pytest

from gam_jax.data import grain_pipeline
from gam_jax.data.augment import AugmentConfig
from gam_jax.data.config import DataConfig, MixtureConfig
from gam_jax.data.grain_loader import GrainLoader, loader_for_step
from gam_jax.data.window import WindowConfig


@pytest.fixture(scope="module")
def cfg(ar_root):
    return DataConfig(
        mixture=MixtureConfig(datasets=("mimicgen_fix", "robocasa365_fix")),
        data_dir=str(ar_root),
        backend="grain",
        augment=AugmentConfig(image_size=16),  # the paper's random augmentation
        window=WindowConfig(H=2, C=3),
        batch_size=4,
        parallel=2,
        seed=11,
    )


def _loader(cfg):
    return GrainLoader(grain_pipeline.build(cfg, process_index=0, process_count=1))


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_resume_is_exact(cfg, tmp_path):
    first = _loader(cfg)
    for _ in range(5):  # N = 5
        next(first)
    first.save(tmp_path / "ckpt")
    expected = [next(first) for _ in range(4)]  # M = 4
    again = _loader(cfg)
    again.restore(tmp_path / "ckpt")
    assert again.step == 5
    for want in expected:
        _same(next(again), want)
    # A loader that is not restored gives other batches (the test can fail).
    fresh = _loader(cfg)
    assert not np.array_equal(next(fresh)["images"], expected[0]["images"])


def test_resume_across_epochs_and_bad_checkpoints(cfg, tmp_path):
    small = dataclasses.replace(
        cfg, mixture=MixtureConfig(datasets=("gam_sim_fix",), gam_sim_weight=1.0)
    )
    a = _loader(small)
    flat = []
    for _ in range(12):  # 33 samples an epoch: 48 run into the second epoch
        next(a)
        flat += list(zip(a.last_meta.episode, a.last_meta.frame.tolist(), strict=True))
    assert len(set(flat[:33])) == 33  # every sample once per epoch
    assert set(flat[33:]) <= set(flat[:33])
    assert flat[33:] != flat[: len(flat) - 33]  # ... in a new order each epoch
    a.save(tmp_path / "c")
    want = next(a)
    b = _loader(small)
    b.restore(tmp_path / "c")
    _same(next(b), want)
    other = _loader(dataclasses.replace(small, seed=12))
    with pytest.raises(ValueError, match="seed"):
        other.restore(tmp_path / "c")
    with pytest.raises(FileNotFoundError, match="grain_state.json"):
        b.restore(tmp_path / "nothing")


def test_reseed_mode(cfg):
    a = loader_for_step(cfg, 0)
    b = loader_for_step(cfg, 100)
    assert b.step == 100 and b.pipeline.seed != a.pipeline.seed
    assert not np.array_equal(next(a)["images"], next(b)["images"])


def test_resume_inside_the_orbax_checkpoint(cfg, tmp_path):
    import jax
    import jax.numpy as jnp

    from gam_jax.train.checkpoints import Checkpoints
    from gam_jax.train.config import CheckpointConfig

    ckpts = Checkpoints(tmp_path, CheckpointConfig(async_save=False), with_data=True)
    loader = _loader(cfg)
    for _ in range(3):
        next(loader)
    state = {"w": jnp.arange(4.0)}
    ckpts.save(3, state, {"step": 3}, loader)
    ckpts.wait()
    want = [next(loader) for _ in range(3)]
    files = sorted(p.name for p in (tmp_path / "checkpoints" / "3" / "data").rglob("*.json"))
    assert files == ["grain_state.json", "loader.json"]
    restored = _loader(cfg)
    abstract = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), state
    )
    got_state, meta = ckpts.restore(3, abstract, restored)
    assert meta["step"] == 3 and restored.step == 3
    np.testing.assert_array_equal(got_state["w"], state["w"])
    for w in want:
        _same(next(restored), w)


def test_worker_processes_give_the_same_batches_and_resume(cfg, tmp_path):
    workers = dataclasses.replace(cfg, grain_workers=2)
    a = _loader(workers)
    for _ in range(2):
        next(a)
    a.save(tmp_path / "w")
    want = [next(a) for _ in range(2)]
    a.close()
    b = _loader(workers)
    b.restore(tmp_path / "w")
    for w in want:
        _same(next(b), w)
    b.close()
    threads = _loader(cfg)  # the stream is a function of the position: same batches
    ref = [next(threads) for _ in range(4)]
    for w, r in zip(want, ref[2:], strict=True):
        _same(w, r)


def test_config_and_wrong_directory_errors(data_root):
    with pytest.raises(ValueError, match="backend must be one of"):
        DataConfig(backend="torch")
    with pytest.raises(ValueError, match="grain_workers"):
        DataConfig(grain_workers=-1)
    # TFRecord datasets given to the grain backend: the error says what to run.
    tf_dir = DataConfig(
        mixture=MixtureConfig(datasets=("mimicgen_fix",)), data_dir=str(data_root), backend="grain"
    )
    with pytest.raises(grain_pipeline.DataError, match="convert_arrayrecord"):
        grain_pipeline.open_sources(tf_dir)
